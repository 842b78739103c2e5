"""The component kinds, declared once: each kind's name, its interface in :mod:`sare.interfaces`,
and the recipe keys that hold a component of it. Adding a kind is one row of :data:`KINDS`.

The registry lists kinds in this order (:meth:`sare.registry.Registry.kinds`), built components
are checked against the interface named here (:func:`sare.interfaces.check_interface`), and the
recipe's component slots are these rows' slots (:data:`sare.recipe_slots.SLOTS`). Torch-free.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any


def _always(recipe: Any) -> bool:
    return True


@dataclass(frozen=True)
class Slot:
    """One recipe key holding a component node (or, with ``many``, a list of them)."""

    key: str
    many: bool = False
    #: constructor arguments the stage offers; a component takes those its constructor names
    runtime: tuple[str, ...] = ()
    #: built, not only checked, when a recipe is validated (nothing to read, nothing to allocate)
    cheap: bool = False
    #: whether a recipe (a DictConfig) uses the slot (an unused node is neither checked nor hashed)
    used: Callable[[Any], bool] = _always
    #: the kind of component it holds (filled in from its row of :data:`KINDS`)
    kind: str = ""


@dataclass(frozen=True)
class Kind:
    """A component kind: its registry name, its interface class and its recipe slots."""

    name: str
    interface: str  # a class of sare.interfaces
    slots: tuple[Slot, ...] = ()


KINDS: tuple[Kind, ...] = (
    Kind("encoder", "Encoder", (Slot("model.encoder"),)),
    Kind("backbone", "Backbone", (Slot("model.backbone"),)),
    Kind("head", "Head", (Slot("model.heads", many=True, runtime=("width",)),)),
    Kind("surface_head", "SurfaceHead", (Slot("model.surface_head", used=lambda r: r.model.get("surface_head") is not None),)),
    Kind("sampler", "Sampler", (Slot("eval.sampler", cheap=True), Slot("eval.refine_sampler", cheap=True, used=lambda r: bool(r.eval.refine)))),
    Kind("verifier", "Verifier", (Slot("eval.verifier", used=lambda r: bool(r.eval.refine)),)),
    Kind("allocator", "Allocator", (Slot("data.allocator", cheap=True), Slot("eval.allocator", cheap=True, used=lambda r: r.eval.allocator is not None))),
    Kind("fracturer", "Fracturer", (Slot("data.generate.fracturer", used=lambda r: r.data.generate is not None),)),
    Kind("reader", "Reader", (Slot("data.reader", runtime=("root", "split")),)),
    Kind("launcher", "Launcher", (Slot("run.launcher", runtime=("jobs", "out", "progress_seconds")),)),
    Kind("registrar", "Registrar", (Slot("eval.registrar", used=lambda r: r.eval.registrar is not None),)),
    Kind("assembly", "Assembly"),  # nested in a registrar's node (eval.registrar.assembly), no slot of its own
    Kind("logger", "Logger", (Slot("train.loggers", many=True),)),
)

KIND_NAMES: tuple[str, ...] = tuple(kind.name for kind in KINDS)
