"""Interfaces of the component kinds. Tensor layouts follow :mod:`sare.batch` (N queries, P
fragments, B objects, K = max fragments per object); they are not repeated per component.

Model kinds (encoder, backbone, head) are ``torch.nn.Module`` subclasses; the others are plain
classes. :func:`check_interface` is what ``registry.build`` callers use to enforce them.
"""

from __future__ import annotations

import abc
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch import Tensor, nn

from sare.batch import QueryBatch
from sare.errors import SareError
from sare.kinds import KINDS

if TYPE_CHECKING:
    import trimesh

    from sare.fragments import FragmentSet

#: ``field(x_t, t) -> v``: x_t (N, 3), t (B,) per object; returns velocities (N, 3).
VelocityField = Callable[[Tensor, Tensor], Tensor]


class Encoder(nn.Module, abc.ABC):
    """Dense surface samples + queries -> one latent per query: ``forward(batch) -> (N, latent_dim)``.

    Works in the fragments' input frames (``batch.coord_in``, ``batch.dense_coord``), as
    :func:`sare.data.preprocess.pose_object` makes them: a free fragment centred on the mean of its
    dense samples and turned by an unknown rotation (a random one in training; its principal axes
    with ``data.canonical``), the anchor in the assembled frame centred on its own mean; every
    coordinate divided by the object's scale (the radius of the sphere with the fragments' total
    area), so an object spans about [-1, 1] whatever its units. Normals are unit vectors in the
    same frames. A query's latent may depend only on its own fragment.
    """

    latent_dim: int
    #: frozen encoders run under ``torch.no_grad`` and are excluded from the optimiser (:meth:`freeze`)
    frozen: bool = False

    @abc.abstractmethod
    def forward(self, batch: QueryBatch) -> Tensor: ...

    def freeze(self) -> None:
        """No gradients, no optimiser updates, eval mode kept (``train()`` leaves it in eval)."""
        self.frozen = True
        self.requires_grad_(False)
        self.eval()

    def train(self, mode: bool = True) -> Encoder:
        return super().train(mode and not self.frozen)

    def __call__(self, batch: QueryBatch) -> Tensor:
        with torch.set_grad_enabled(torch.is_grad_enabled() and not self.frozen):
            return super().__call__(batch)


@dataclass
class BackboneOutput:
    velocity: Tensor  # (N, 3)
    hidden: dict[int, Tensor] = field(default_factory=dict)  # layer (1-based) -> (N, width)


class Backbone(nn.Module, abc.ABC):
    """Velocity field ``v(x_t, t | cond)``; ``cond`` is the (N, width) conditioning token.

    ``layers`` lists the 1-based layer indices whose output tokens are returned in ``hidden``.
    """

    width: int
    num_layers: int
    #: what ``velocity`` holds: ``"points"`` (a per-query field) or ``"rigid"`` (the clean assembly
    #: from per-fragment rigid motions; SARe-Gen then needs ``model.prediction: x0``)
    output: str = "points"

    @abc.abstractmethod
    def forward(
        self, x_t: Tensor, t: Tensor, cond: Tensor, batch: QueryBatch, layers: Sequence[int] = ()
    ) -> BackboneOutput: ...


class Head(nn.Module, abc.ABC):
    """A structural prediction on intermediate tokens ``h`` (N, width).

    ``target`` names the label it predicts (``"fracture"``: logits (N,), ``"contact"``: logits
    (B, K, K)). ``loss`` is its training loss, ``probabilities`` maps logits to [0, 1].
    """

    target: str
    #: the loss term's weight in SARe-Gen's training loss
    weight: float

    @abc.abstractmethod
    def forward(self, h: Tensor, batch: QueryBatch) -> Tensor: ...

    @abc.abstractmethod
    def loss(self, logits: Tensor, batch: QueryBatch) -> Tensor: ...

    def probabilities(self, logits: Tensor) -> Tensor:
        return torch.sigmoid(logits)


class SurfaceHead(nn.Module, abc.ABC):
    """Per-sample fracture probability on one fragment's dense surface samples, read from the
    samples alone (an extension of the paper's per-query head: narrow fracture strips get too few
    queries). Fitted once, on ground-truth labels of the training split, before the flow trains
    (:func:`sare.train.surface.fit_surface_head`); its weights travel in the checkpoint.
    """

    #: uniform samples per fragment it reads (descriptors depend on the sampling density)
    points: int

    def __init__(self) -> None:
        super().__init__()
        self.register_buffer("fitted_flag", torch.tensor(0.0))  # 1 once fitted (a float: state dicts stay arithmetic)

    @abc.abstractmethod
    def fit(self, surfaces: Sequence[SurfacePoints], labels: Sequence[np.ndarray], seed: int) -> dict[str, float]:
        """Fit on fragments' samples and their (n_i,) bool labels; returns summary numbers."""

    @abc.abstractmethod
    def probability(self, surface: SurfacePoints) -> np.ndarray:
        """(n,) fracture probability of each of ``surface``'s ``points`` samples."""

    @property
    def fitted(self) -> bool:
        """Whether :meth:`fit` has run: ``fit`` sets the buffer ``fitted_flag`` to 1, so it travels in the checkpoint."""
        return bool(self.fitted_flag.item())


@dataclass
class Guide:
    """RePaint-style guidance: pull ``mask`` queries towards ``(1-t)·reference + t·noise``."""

    mask: Tensor  # (N,) bool
    reference: Tensor  # (N, 3)
    alpha: float | None = None  # None: the sampler's own alpha


class Sampler(abc.ABC):
    """Integrates the flow from noise ``x1`` at t=1 to data at t=0.

    Queries of hard-clamped fragments (``batch.hard``) are kept at ``batch.coord_in`` throughout.
    """

    #: each step goes through the per-fragment rigid fit of the clean estimate, so a constant field
    #: does not move the points by exactly its velocity
    rigid_projection: bool = False

    @abc.abstractmethod
    def sample(
        self,
        field: VelocityField,
        x1: Tensor,
        batch: QueryBatch,
        guide: Guide | None = None,
    ) -> Tensor: ...


@dataclass
class EdgeDecision:
    first: int
    second: int
    score: float
    kept: bool
    reason: str
    overlap: float = 0.0
    fracture_match: float = 0.0


@dataclass
class ObjectVerification:
    edges: list[EdgeDecision]
    stable: list[int]  # local fragment indices in verified subassemblies

    def to_dict(self) -> dict[str, Any]:
        return {
            "candidates": [[e.first, e.second, round(e.score, 4)] for e in self.edges],
            "kept": [[e.first, e.second] for e in self.edges if e.kept],
            "rejected": [{"edge": [e.first, e.second], "reason": e.reason} for e in self.edges if not e.kept],
            "stable": self.stable,
        }


def stable_mask(results: list[ObjectVerification], batch: QueryBatch) -> Tensor:
    """(P,) bool: fragments that belong to a verified subassembly of their object."""
    mask = torch.zeros(batch.num_fragments, dtype=torch.bool, device=batch.device)
    for b, res in enumerate(results):
        if res.stable:
            local = torch.as_tensor(res.stable, device=batch.device)
            mask |= (batch.part_obj == b) & torch.isin(batch.part_local, local)
    return mask


class Verifier(abc.ABC):
    """Checks predicted contact edges geometrically and returns verified subassemblies per object.

    ``coords``: first-pass assembled query positions (N, 3); ``frac_prob``: (N,) fracture-region
    probabilities; ``contact_prob``: (B, K, K).
    """

    @abc.abstractmethod
    def verify(
        self, coords: Tensor, frac_prob: Tensor, contact_prob: Tensor, batch: QueryBatch
    ) -> list[ObjectVerification]: ...


@dataclass
class SurfacePoints:
    """Dense surface samples of one fragment in its input frame (normalised units)."""

    points: np.ndarray  # (n, 3)
    normals: np.ndarray  # (n, 3) unit, outward


@dataclass
class PairEvidence:
    """What registering fragment ``second`` onto fragment ``first`` found (local indices, normalised units).

    ``fit``: fraction of the mating patch points within tolerance; ``rmse``: their RMS distance;
    ``penetration``: fraction of the smaller fragment's points inside the other; ``coverage``: the
    mated share of the smaller fracture patch; ``transform`` (4, 4) maps second's input frame to first's.
    """

    first: int
    second: int
    kept: bool
    reason: str
    fit: float = 0.0
    rmse: float = float("inf")
    penetration: float = 0.0
    coverage: float = 0.0
    contact_prob: float = 0.0
    score: float = 0.0
    margin: float = 0.0  # score lead over the best clearly different pose: near 0 means ambiguous
    transform: np.ndarray | None = None
    seeded: bool = False  # the pose grew from the flow's (Registrar.register's ``initial``), not from the search

    def to_dict(self) -> dict[str, Any]:
        keys = ("fit", "rmse", "penetration", "coverage", "contact_prob", "score", "margin")
        finite = {k: (round(float(getattr(self, k)), 5) if np.isfinite(getattr(self, k)) else None) for k in keys}
        return {"edge": [self.first, self.second], "kept": self.kept, "reason": self.reason, **finite, "seeded": self.seeded}


@dataclass
class Registration:
    """Per-object result of a registrar: poses input frame -> assembled frame (the anchor's)."""

    rotations: np.ndarray  # (K, 3, 3)
    translations: np.ndarray  # (K, 3)
    placed: np.ndarray  # (K,) bool: pose from registration (the anchor and fixed fragments included)
    confidence: np.ndarray  # (K,) in [0, 1]: registration evidence for the fragment's pose
    edges: list[PairEvidence]
    subassemblies: list[list[int]]  # connected groups of placed fragments (local indices)
    fracture_mask: str | None = None  # which fracture probability it read, as the pipeline records it ("heads", "facet_prior")
    query_fracture: np.ndarray | None = None  # (M,) that probability at the model's queries (the pipeline's; SARe-Refine's verifier reads it)
    from_flow: tuple[int, ...] | None = None  # placed fragments whose pose grew from the flow's (None: no flow poses given)

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "placed": [int(i) for i in np.flatnonzero(self.placed)],
            "confidence": [round(float(c), 4) for c in self.confidence],
            "edges": [e.to_dict() for e in self.edges],
            "subassemblies": self.subassemblies,
        }
        if self.fracture_mask is not None:
            out["fracture_mask"] = self.fracture_mask
        if self.from_flow is not None:
            out["from_flow"] = [int(i) for i in self.from_flow]
        return out


class Registrar(abc.ABC):
    """Recovers rigid poses by registering the mating fracture surfaces of predicted contacts.

    ``surfaces[i]``: dense samples of fragment i in its input frame; ``frac_prob[i]``: (n_i,)
    fracture probability per sample; ``contact_prob``: (K, K); the anchor (and every ``fixed``
    fragment) keeps its input pose. Fragments it cannot place keep ``placed = False``.
    ``partner_prob[i]`` (optional): (n_i, K) probability that a sample touches fragment j, which
    says which part of the fracture region mates with which neighbour. ``initial`` (optional):
    (D, K, 4, 4) poses, input frame -> assembled frame, from D draws of the flow: starting
    hypotheses the registrar weighs against its own search by the same geometric evidence.
    """

    @abc.abstractmethod
    def register(
        self,
        surfaces: Sequence[SurfacePoints],
        frac_prob: Sequence[np.ndarray],
        contact_prob: np.ndarray,
        anchor: int,
        fixed: Sequence[int] = (),
        seed: int = 0,
        partner_prob: Sequence[np.ndarray] | None = None,
        initial: np.ndarray | None = None,
    ) -> Registration: ...


class Assembly(abc.ABC):
    """How a registrar chains pairwise registrations into poses: a nested component of the
    registrar's node (``registrar: {name: fracture_match, assembly: {name: greedy, ...}}``).

    ``fragments`` and ``context`` are the registrar's own prepared fragments and shared settings,
    so an assembly is written for the registrar that takes it; ``contact_prob``: (K, K), symmetric;
    the ``roots`` (anchor and fixed fragments) stay at identity. Returns the world poses (4, 4) of
    the fragments it placed, the evidence that placed each free one, and every pair's evidence.
    """

    @abc.abstractmethod
    def assemble(
        self, fragments: Sequence[Any], contact_prob: np.ndarray, roots: Sequence[int], context: Any, rng: np.random.Generator
    ) -> tuple[dict[int, np.ndarray], dict[int, PairEvidence], list[PairEvidence]]: ...


class Allocator(abc.ABC):
    """Splits a query budget over fragments: returns K non-negative ints summing to ``budget``."""

    @abc.abstractmethod
    def allocate(self, areas: Sequence[float], budget: int) -> list[int]: ...


class Fracturer(abc.ABC):
    """Breaks a watertight mesh into ``num_pieces`` watertight, mating fragments (same frame)."""

    @abc.abstractmethod
    def fracture(self, mesh: trimesh.Trimesh, num_pieces: int, seed: int) -> list[trimesh.Trimesh]: ...


class Reader(abc.ABC):
    """A dataset format: ``items()`` lists instance ids, ``read(item)`` loads one fragment set."""

    @abc.abstractmethod
    def items(self) -> list[str]: ...

    @abc.abstractmethod
    def read(self, item: str) -> FragmentSet: ...

    def __len__(self) -> int:
        return len(self.items())


class Launcher(abc.ABC):
    """Runs a sweep's independent jobs: picklable zero-argument callables returning picklable
    results (see :class:`sare.sweep.PointJob`). ``launch`` returns results in input order; jobs
    report their own failures in their results. ``jobs`` is the requested parallelism."""

    jobs: int
    #: each job writes its own log (a Slurm job's stdout), so jobs print training progress even in parallel
    own_output: bool = False

    @abc.abstractmethod
    def launch(self, jobs: Sequence[Callable[[], Any]]) -> list[Any]: ...


class Logger(abc.ABC):
    """Records a training run's metrics (files, TensorBoard, a tracking service).

    ``open`` is called once before the first row: ``directory`` is the training directory,
    ``start`` the step training (re)starts from (rows an interrupted run logged past it are
    dropped), ``config`` the run's settings. ``log`` receives one row: ``split`` is ``"train"``
    (loss terms, lr, grad norm) or ``"val"`` (validation metrics). ``close`` flushes; it is
    called when training ends or stops early.
    """

    @abc.abstractmethod
    def open(self, directory: Path, start: int, config: Mapping[str, Any]) -> None: ...

    @abc.abstractmethod
    def log(self, step: int, metrics: Mapping[str, float], split: str = "train") -> None: ...

    def close(self) -> None:  # noqa: B027 - optional hook, not abstract
        """Flush and release; the default has nothing to release."""


#: kind -> its interface, as the kinds table names them (:data:`sare.kinds.KINDS`)
INTERFACES: dict[str, type] = {kind.name: globals()[kind.interface] for kind in KINDS}


#: the annotations an interface declares, as the types a built component's attributes must have
_DECLARED_TYPES: dict[str, type | tuple[type, ...]] = {"int": int, "str": str, "bool": bool, "float": (int, float)}
_UNSET = object()


def check_interface(kind: str, obj: object, name: str) -> None:
    """Raise a one-line :class:`SareError` unless a built component subclasses its kind's interface
    and has every attribute the interface declares (what the core reads), of the declared type."""
    base = INTERFACES.get(kind)
    if base is None:
        return
    if not isinstance(obj, base):
        raise SareError(f"{kind} '{name}' built {type(obj).__name__}, which is not a sare.interfaces.{base.__name__}; subclass it")
    for attr, annotation in base.__annotations__.items():
        expected = _DECLARED_TYPES.get(str(annotation))
        value = getattr(obj, attr, _UNSET)
        if value is _UNSET or (expected is not None and not isinstance(value, expected)):
            got = "does not set it" if value is _UNSET else f"set it to {type(value).__name__} {value!r}"
            raise SareError(f"{kind} '{name}' ({type(obj).__name__}) {got}: sare.interfaces.{base.__name__} declares '{attr}: {annotation}', which the core reads")

