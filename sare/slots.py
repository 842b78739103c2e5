"""The recipe's component slots, declared once: which key holds which component kind, and which
constructor arguments the stage supplies (they are not recipe keys).

The recipe loader opens these keys and merges them by one rule (:func:`sare.config.assign`), the
registry resolves them (:meth:`sare.registry.Registry.resolve`), and validation, the train key,
the eval fingerprint and ``resolved.yaml`` all walk the same table (:func:`recipe_nodes`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from omegaconf import DictConfig, ListConfig, OmegaConf


def _always(recipe: DictConfig) -> bool:
    return True


@dataclass(frozen=True)
class Slot:
    """One recipe key holding a component node (or, with ``many``, a list of them)."""

    key: str
    kind: str
    many: bool = False
    #: constructor arguments the stage offers; a component takes those its constructor names
    runtime: tuple[str, ...] = ()
    #: built, not only checked, when a recipe is validated (nothing to read, nothing to allocate)
    cheap: bool = False
    #: whether a recipe uses the slot (an unused node is neither checked nor hashed)
    used: Callable[[DictConfig], bool] = _always


SLOTS: tuple[Slot, ...] = (
    Slot("run.launcher", "launcher", runtime=("jobs", "out")),
    Slot("data.generate.fracturer", "fracturer", used=lambda r: r.data.generate is not None),
    Slot("data.reader", "reader", runtime=("root", "split")),
    Slot("data.allocator", "allocator", cheap=True),
    Slot("model.encoder", "encoder"),
    Slot("model.backbone", "backbone"),
    Slot("model.heads", "head", many=True, runtime=("width",)),
    Slot("model.surface_head", "surface_head", used=lambda r: r.model.get("surface_head") is not None),
    Slot("eval.sampler", "sampler", cheap=True),
    Slot("eval.refine_sampler", "sampler", cheap=True, used=lambda r: bool(r.eval.refine)),
    Slot("eval.verifier", "verifier", used=lambda r: bool(r.eval.refine)),
    Slot("eval.allocator", "allocator", cheap=True, used=lambda r: r.eval.allocator is not None),
    Slot("eval.registrar", "registrar", used=lambda r: r.eval.registrar is not None),
    Slot("train.loggers", "logger", many=True),
)

BY_KEY: dict[str, Slot] = {s.key: s for s in SLOTS}


def node_name(node: Any) -> str | None:
    """The ``name`` of a component node (a bare string is a node with that name)."""
    if isinstance(node, str):
        return node
    if isinstance(node, (dict, DictConfig)):
        name = node.get("name")
        return name if isinstance(name, str) else None
    return None


def plain(node: Any) -> Any:
    """A node as plain Python (interpolations resolved); a bare name becomes ``{name: ...}``."""
    if isinstance(node, (DictConfig, ListConfig)):
        node = OmegaConf.to_container(node, resolve=True)
    return {"name": node} if isinstance(node, str) else node


def recipe_nodes(recipe: DictConfig) -> dict[str, tuple[Slot, dict[str, Any]]]:
    """Every component node the recipe uses: dotted key (``model.heads.0``) -> (slot, plain node)."""
    out: dict[str, tuple[Slot, dict[str, Any]]] = {}
    for slot in SLOTS:
        if not slot.used(recipe):
            continue
        value = OmegaConf.select(recipe, slot.key)
        if slot.many:
            for i, item in enumerate(plain(value) or []):
                out[f"{slot.key}.{i}"] = (slot, plain(item))
        elif value is not None:
            out[slot.key] = (slot, plain(value))
    return out
