"""The recipe schema: one typed dataclass per fixed section (``train`` and ``eval`` are
:mod:`sare.settings`'), with the value ranges each key allows (:mod:`sare.value_ranges`).
Component nodes are typed ``Any`` here and checked against their constructors by the registry."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from sare.settings import InferenceSettings, TrainSettings
from sare.value_ranges import bounded, folder_name, pieces_range


@dataclass
class RunSection:
    name: str = folder_name("run")  # the sweep folder under run.out
    out: str = "runs"
    seed: int = bounded(0, ge=0)
    device: str = "auto"  # auto | cpu | cuda
    threads: int | None = bounded(None, ge=1)  # torch intra-op threads (per process); None = torch's default
    train_processes: int = bounded(1, ge=1)  # >1: the train stage runs DistributedDataParallel workers (gloo on CPU)
    stages: list[str] = field(default_factory=lambda: ["data", "train", "eval"])
    jobs: int = bounded(1, ge=1)
    launcher: Any = field(default_factory=lambda: {"name": "local"})


@dataclass
class ShapesSection:
    """The procedural objects (sare.data.shapes.ShapeSpace)."""

    families: Any = "classic"  # classic (8) | all (18) | a list of family names
    stretch: float = 0.0  # random non-uniform scaling: per-axis log-scale in [-stretch, stretch]
    random_up: bool = False  # each object turned by a random rotation (its up axis points anywhere)


@dataclass
class GenerateSection:
    objects: int = bounded(40, ge=1)
    pieces: str = pieces_range("2-5")
    fractures: int = bounded(2, ge=1)
    seed: int = bounded(0, ge=0)
    subset: str = folder_name("everyday")
    fracturer: Any = field(default_factory=lambda: {"name": "voronoi"})
    meshes: list[str] | None = None  # mesh files / folders to fracture instead of `objects` procedural shapes
    shapes: ShapesSection = field(default_factory=lambda: ShapesSection())


@dataclass
class DataSection:
    root: str = "data/quickstart"
    generate: GenerateSection | None = field(default_factory=GenerateSection)
    reader: Any = field(default_factory=lambda: {"name": "breaking_bad", "subset": "everyday"})
    queries: int = bounded(5120, ge=1)
    dense_per_query: int = bounded(4, ge=1)
    min_dense: int = bounded(64, ge=1)
    allocator: Any = field(default_factory=lambda: {"name": "area"})
    max_parts: int = bounded(20, ge=2)
    frac_tau: float | None = bounded(None, gt=0)  # None: RPF's sqrt(2 A / N + 1e-4)
    contact_min_queries: int = bounded(3, ge=0)
    random_rotation: bool = True  # training: random rotation of the whole object
    random_rotation_axis: str | None = None  # x | y | z: rotate about this axis only (objects stay upright)
    part_rotation: bool = True  # fragments arrive randomly rotated (False: only displaced, upright known)
    canonical: str = "none"  # none | pca | pca_parts: fragments in their principal-axes frames (see pose_object)
    known_prob: float = bounded(0.0, ge=0, le=1)  # training: chance of marking a random connected subset known (s_i = 1), as SARe-Refine's second pass does
    max_train_objects: int | None = bounded(None, ge=1)
    max_eval_objects: int | None = bounded(None, ge=1)


@dataclass
class ModelSection:
    encoder: Any = field(default_factory=lambda: {"name": "shapevae"})
    backbone: Any = field(default_factory=lambda: {"name": "dit"})
    heads: list[Any] = field(default_factory=lambda: ["fracture", "contact"])
    head_layer: int = 4
    fourier_freqs: int = 10
    prediction: str = "velocity"  # velocity (paper) | x0: the network outputs the clean assembly
    # flow time of a separate, shape-only pass the heads are trained on (1.0: the noise alone, what
    # eval.structure_time 1.0 reads); null: the heads read the flow pass, as in the paper
    head_time: float | None = bounded(None, ge=0.0, le=1.0)
    max_parts: int = bounded(64, ge=2)
    # e.g. {name: descriptor_mlp}: fracture probability on the registrar's dense samples from local
    # geometry, fitted on the training split before the flow trains; null = the query head's field
    surface_head: Any = None


@dataclass
class Recipe:
    run: RunSection = field(default_factory=RunSection)
    data: DataSection = field(default_factory=DataSection)
    model: ModelSection = field(default_factory=ModelSection)
    train: TrainSettings = field(default_factory=TrainSettings)
    eval: InferenceSettings = field(default_factory=InferenceSettings)
    sweep: dict[str, Any] = field(default_factory=dict)
