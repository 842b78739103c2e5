"""The typed ``train`` and ``eval`` sections of a recipe (torch-free, so recipes load cheaply).

:class:`InferenceSettings` carries the eval section from a recipe, or from a run's
``resolved.yaml``, to :meth:`sare.inference.Pipeline.from_settings`: the evaluator, the sweeps and
``sare assemble`` all build their pipeline from it, so none keeps its own copy or defaults.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from sare.errors import ConfigError, close_match
from sare.value_ranges import bounded, check_bounds

#: what the registrar is told about fracture surfaces and contacts: the heads' predictions (both,
#: only where the fracture surfaces are, only which fragments touch), ground truth (which samples
#: touch which neighbour, or only which are fracture surface), or nothing
LABELS = ("predicted", "predicted_fracture", "predicted_contact", "oracle", "oracle_fracture", "none")

#: the heads each ``eval.registrar_labels`` reads: every set listed must meet the model's heads
STRUCTURE_NEEDS: dict[str, tuple[frozenset[str], ...]] = {
    "predicted": (frozenset({"contact"}), frozenset({"fracture", "partner"})),
    "predicted_fracture": (frozenset({"fracture", "partner"}),),
    "predicted_contact": (frozenset({"contact"}),),
}


def missing_structure(labels: str, heads: set[str]) -> str | None:
    """Why a registrar told ``labels`` cannot read a model with ``heads`` (None: it can)."""
    for need in STRUCTURE_NEEDS.get(labels, ()):
        if not need & heads:
            return f"eval.registrar_labels '{labels}' reads the {' or '.join(sorted(need))} head, but the model has heads {sorted(heads) or '[]'}"
    return None


@dataclass
class InferenceSettings:
    """How a model is run and scored: the recipe's ``eval`` section."""

    split: str = "val"
    root: str | None = None  # evaluate on this Breaking Bad root (e.g. a real-object set); None = data.root
    max_parts: int | None = bounded(None, ge=2)  # evaluate objects of up to this many fragments (None: data.max_parts); at most the checkpoint's model.max_parts
    sampler: Any = field(default_factory=lambda: {"name": "euler", "steps": 50})
    samples: int = bounded(1, ge=1, le=64)  # each sample is a full sampling run; `sare assemble --samples` has the same bound
    refine: bool = False
    refine_sampler: Any = field(default_factory=lambda: {"name": "refine", "alpha": 0.5})
    verifier: Any = field(default_factory=lambda: {"name": "voxel"})
    protocol: str = "garf"
    buckets: list[list[int]] = field(default_factory=lambda: [[2, 20], [21, 50]])
    queries: int | None = bounded(None, ge=1)  # test-time budget; None = data.queries
    allocator: Any = None  # test-time allocator; None = data.allocator
    registrar: Any = None  # e.g. {name: fracture_match}: poses from registering predicted fracture surfaces; None = flow only
    structure_time: float = bounded(0.0, ge=0.0, le=1.0)  # flow time the structure heads are read at: 0 the sampled assembly (paper), 1 the noise (shape only)
    # the flow model checks the registrar's assembly: each placed fragment's confidence is scaled by
    # how little the denoiser moves it (false: the registrar's confidence alone)
    flow_check: bool = False
    # the flow's sampled poses (every draw's) seed the registrar's hypotheses; the registrar's own
    # geometric evidence chooses between them and its search's, fragment by fragment
    flow_seeds: bool = False
    registrar_labels: str = "predicted"  # one of LABELS (checked by the Pipeline): the heads' predictions, ground truth (upper bounds), or none (all points, all pairs)
    batch_size: int = bounded(8, ge=1)
    gallery: int = 0  # >0: views (GLB, preview, contacts) of the N worst objects and gallery.md in the eval folder
    precision: str = "fp32"  # fp32 | bf16 | fp16: autocast of the inference forward passes (checked by sare.precision)
    points: int = bounded(5000, ge=1)  # fixed area-weighted surface samples per object that PA / CD are measured on (GARF: 5000)
    workers: int = bounded(1, ge=1)  # processes the registrar runs a batch's objects in; the results do not depend on it
    surface_head: bool = True  # the registrar reads the model's surface head (when it has one) for fracture probabilities; false: the query head's field
    # where the registrar reads the surface head, the transformer's query fracture head joins it:
    # fracture probability (1 - w) * surface head + w * query head (0: the surface head alone)
    fracture_fusion: float = bounded(0.0, ge=0.0, le=1.0)
    # fracture probability from the meshes' facet roughness (FacetPrior's keys), for pieces broken
    # like Breaking Bad's, along a tetrahedral mesh; None: the heads alone
    facet_prior: Any = None

    def __post_init__(self) -> None:  # the recipe schema's ranges also hold for settings built in Python
        check_bounds(vars(self), InferenceSettings, "InferenceSettings", "eval.")

    @classmethod
    def from_section(cls, values: Mapping[str, Any], origin: str) -> InferenceSettings:
        """Settings from a plain ``eval`` mapping (a recipe's, or a ``resolved.yaml``'s); an unknown
        key is a one-line error naming ``origin``, a missing one takes its default."""
        known = [f.name for f in dataclasses.fields(cls)]
        for key in values:
            if key not in known:
                raise ConfigError(f"{origin}: unknown key 'eval.{key}'.{close_match(str(key), known)} Valid keys under 'eval': {', '.join(known)}.")
        try:
            return cls(**dict(values))
        except ConfigError as exc:
            raise ConfigError(f"{origin}: {exc}") from None

    def to_dict(self) -> dict[str, Any]:
        """Plain data (for ``report.json``)."""
        return dataclasses.asdict(self)


#: how a facet prior meets the heads' fracture probability: it replaces it on mesh pieces, or the larger of the two counts
FACET_COMBINE = ("replace", "max")
#: what the facet prior reads off a mesh: how sharply its faces turn, how much angle its vertices
#: leave (Gaussian curvature), or both at once (the smaller of the two probabilities)
FACET_CUES = ("roughness", "defect", "both")
#: when the registrar reads a facet prior: always, or as a fallback where the heads' assembly is
#: not confident, keeping whichever of the two assemblies the registrar is more confident of
FACET_USE = ("always", "fallback")


@dataclass(frozen=True)
class FacetPrior:
    """``eval.facet_prior``: a mesh sample is fracture surface with probability
    sigmoid((roughness - threshold_deg) / width_deg), roughness being
    :func:`sare.geometry.facets.facet_roughness` of its face over ``rings`` rings; point-cloud
    pieces keep the heads' probability. ``cue: defect`` reads
    sigmoid((defect - defect_deg) / defect_width_deg) of
    :func:`sare.geometry.facets.facet_defect` instead, ``cue: both`` the smaller of the two: a
    fracture face is rough and leaves angle defect, a coarse cylinder only turns.

    ``use: fallback`` registers with the heads' probability first and again with the prior only
    when a free fragment's confidence stays below ``confident``; the assembly whose free fragments
    the registrar is the more confident of, on average, is kept. Breaking Bad's pieces need the
    prior, the generator's smooth cuts lose by it: the registrar's evidence picks per object.
    (Free fragments below 0.5 were placed right about half the time or less: docs/results/confidence.)"""

    threshold_deg: float = bounded(22.0, gt=0, le=180)
    width_deg: float = bounded(3.0, gt=0)
    rings: int = bounded(2, ge=0, le=10)
    cue: str = "roughness"
    defect_deg: float = bounded(8.0, gt=0, le=360)
    defect_width_deg: float = bounded(2.0, gt=0)
    combine: str = "replace"
    use: str = "always"
    confident: float = bounded(0.5, ge=0, le=1)

    def __post_init__(self) -> None:
        check_bounds(vars(self), FacetPrior, "FacetPrior", "eval.facet_prior.")
        if self.combine not in FACET_COMBINE:
            raise ConfigError(f"eval.facet_prior.combine: '{self.combine}' is not one of {', '.join(FACET_COMBINE)}")
        if self.cue not in FACET_CUES:
            raise ConfigError(f"eval.facet_prior.cue: '{self.cue}' is not one of {', '.join(FACET_CUES)}")
        if self.use not in FACET_USE:
            raise ConfigError(f"eval.facet_prior.use: '{self.use}' is not one of {', '.join(FACET_USE)}")

    @classmethod
    def from_node(cls, node: Any) -> FacetPrior | None:
        """From a recipe node: None, ``true`` (the defaults) or a mapping of the fields."""
        if node is None or node is False:
            return None
        if node is True:
            return cls()
        if not isinstance(node, Mapping):
            raise ConfigError(f"eval.facet_prior must be null, true or a mapping of {', '.join(f.name for f in dataclasses.fields(cls))}, got {node!r}")
        known = [f.name for f in dataclasses.fields(cls)]
        for key in node:
            if key not in known:
                raise ConfigError(f"unknown key 'eval.facet_prior.{key}'.{close_match(str(key), known)} Valid keys: {', '.join(known)}.")
        return cls(**dict(node))


#: values of ``train.slots``
SLOT_ORDERS = ("drawn", "ordered")


@dataclass
class TrainSettings:
    epochs: int = bounded(200, ge=1)
    max_steps: int | None = bounded(None, ge=1)  # overrides epochs when set
    max_minutes: float | None = bounded(None, gt=0)  # stop early (checkpointed, resumable) after this long
    batch_size: int = bounded(32, ge=1)  # global batch of one optimizer step, split across DDP processes
    accumulate: int = bounded(1, ge=1)  # forward/backward passes per optimizer step: each process's share of the batch in this many micro-batches
    precision: str = "fp32"  # fp32 | bf16 | fp16 (autocast; fp16 with loss scaling)
    lr: float = bounded(1e-4, gt=0)
    min_lr: float = bounded(1e-5, ge=0)
    constant_fraction: float = bounded(0.5, ge=0, le=1)  # constant lr for this fraction of the steps, then cosine
    weight_decay: float = 1e-6
    grad_clip: float = bounded(1.0, gt=0)
    timestep: str = "uniform"  # uniform | u_shaped (RPF)
    # drawn: each object's fragments take distinct embedding slots drawn anew each step out of
    # model.max_parts, so every slot trains and one checkpoint takes any K up to max_parts;
    # ordered: fragment i always takes slot i (the paper's e_part(i)), slots >= the training K stay untrained
    slots: str = "drawn"
    log_every: int = bounded(10, ge=1)
    checkpoint_every: int = bounded(200, ge=1)
    val_every: int | None = bounded(None, ge=1)  # evaluate the first val_objects of val_split every this many steps; None: never
    val_objects: int = bounded(16, ge=1)
    val_split: str = "val"
    best_metric: str = "PA"  # validation metric that picks best.safetensors
    best_mode: str | None = None  # max | min; None: max for PA, min for every other metric (CD, RMSE, losses)
    loggers: list[Any] = field(default_factory=lambda: ["csv"])  # logger components, all receive every row
    progress_seconds: float = bounded(30.0, ge=0)  # when stdout is not a terminal: a progress line this often

    def __post_init__(self) -> None:  # the recipe schema's ranges also hold for settings built in Python
        check_bounds(vars(self), TrainSettings, "TrainSettings", "train.")
        if self.slots not in SLOT_ORDERS:
            raise ConfigError(f"train.slots: '{self.slots}' is not one of {', '.join(SLOT_ORDERS)}")


#: ``train`` keys that do not change the trained weights (left out of the checkpoint's key)
NON_WEIGHT_KEYS = ("val_every", "val_objects", "val_split", "best_metric", "best_mode", "loggers", "progress_seconds")
#: keys added after checkpoints were first keyed: hashed only when set away from their default,
#: so existing trainings keep their key
LATER_KEYS = {"accumulate": 1, "precision": "fp32"}


def weight_settings(train: dict[str, Any]) -> dict[str, Any]:
    """The part of a ``train`` section that determines the trained weights (for checkpoint keys)."""
    return {k: v for k, v in train.items() if k not in NON_WEIGHT_KEYS and not (k in LATER_KEYS and v == LATER_KEYS[k])}
