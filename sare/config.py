"""Recipes: YAML files composed with OmegaConf.

- ``base: other.yaml`` inherits (path relative to the recipe, then the bundled ``recipes/``);
  the recipe's own keys win, lists replace. A component node naming another component replaces
  the inherited node; one naming the same component merges into it (:func:`assign`: the same
  rule for CLI overrides and sweep points).
- CLI overrides are OmegaConf dotlists (``train.lr=1e-3``).
- ``sweep:`` maps dotted keys to lists of values; ``-m key=a,b`` on the CLI adds to it with the same
  meaning. Points are the cartesian product, in key order.
- Fixed sections are typed by :class:`Recipe`; component nodes (``{name: ..., **params}``) stay open
  here and are validated by :meth:`sare.registry.Registry.build` against each component's signature.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from omegaconf import DictConfig, ListConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from sare.bounds import bounded, check_bounds, folder_name, pieces_range
from sare.envrefs import refuse_env
from sare.errors import ConfigError, close_match
from sare.slots import BY_KEY, SLOTS, node_name
from sare.train.settings import TrainSettings

RECIPES_DIR = Path(__file__).resolve().parent.parent / "recipes"

#: keys whose contents the recipe schema leaves open: component nodes (validated when resolved,
#: see :mod:`sare.slots`) and the sweep axes
OPEN_KEYS: tuple[str, ...] = (*(slot.key for slot in SLOTS), "sweep")


def _open_components(node: DictConfig) -> None:
    OmegaConf.set_struct(node, True)
    for key in OPEN_KEYS:
        sub = OmegaConf.select(node, key)
        if isinstance(sub, (DictConfig, ListConfig)):
            OmegaConf.set_struct(sub, False)


def replaces(current: Any, new: Any) -> bool:
    """The merge rule for a component node: a node naming another component (or null) replaces
    the current one; a node naming the same component, or no component, is merged into it."""
    return new is None or node_name(new) not in (None, node_name(current))


def assign(node: DictConfig, key: str, value: Any) -> None:
    """Set ``key`` to ``value`` as a child recipe, an override or a sweep point does.

    A component node follows :func:`replaces` (``model.encoder.name=ptv3`` names another
    component too); a list (of heads, loggers) replaces; a mapping merges into a typed section.
    """
    slot_key, _, leaf = key.rpartition(".")
    if leaf == "name" and slot_key in BY_KEY and not BY_KEY[slot_key].many:
        key, value = slot_key, {"name": value}
    if key in BY_KEY and not BY_KEY[key].many:
        value = {"name": value} if isinstance(value, str) else value
        merge = not replaces(OmegaConf.select(node, key), value)
    else:
        merge = isinstance(value, dict) and key not in OPEN_KEYS
    OmegaConf.update(node, key, value, merge=merge, force_add=False)


_ABSENT = object()


def _merge_child(base: DictConfig, child: DictConfig) -> DictConfig:
    """``base:`` inheritance: the child's keys win, component nodes by :func:`replaces`."""
    for slot in SLOTS:
        new = OmegaConf.select(child, slot.key, default=_ABSENT)
        if not slot.many and new is not _ABSENT and replaces(OmegaConf.select(base, slot.key), new):
            OmegaConf.update(base, slot.key, None, merge=False, force_add=True)
    merged = OmegaConf.merge(base, child)
    assert isinstance(merged, DictConfig)
    return merged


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
class EvalSection:
    split: str = "val"
    root: str | None = None  # evaluate on this Breaking Bad root (e.g. a real-object set); None = data.root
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
    registrar_labels: str = "predicted"  # predicted | predicted_fracture | predicted_contact (the heads) | oracle | oracle_fracture (ground truth, upper bounds) | none (all points, all pairs)
    batch_size: int = bounded(8, ge=1)
    gallery: int = 0  # >0: views (GLB, preview, contacts) of the N worst objects and gallery.md in the eval folder
    precision: str = "fp32"  # fp32 | bf16 | fp16: autocast of the inference forward passes (sare.precision)
    points: int = bounded(5000, ge=1)  # fixed area-weighted surface samples per object that PA / CD are measured on (GARF: 5000)
    workers: int = bounded(1, ge=1)  # processes the registrar runs a batch's objects in; the results do not depend on it
    surface_head: bool = True  # the registrar reads the model's surface head (when it has one) for fracture probabilities; false: the query head's field


@dataclass
class Recipe:
    run: RunSection = field(default_factory=RunSection)
    data: DataSection = field(default_factory=DataSection)
    model: ModelSection = field(default_factory=ModelSection)
    train: TrainSettings = field(default_factory=TrainSettings)
    eval: EvalSection = field(default_factory=EvalSection)
    sweep: dict[str, Any] = field(default_factory=dict)


def _read_yaml(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise ConfigError(f"recipe not found: {path} (bundled recipes: {', '.join(sorted(p.name for p in RECIPES_DIR.glob('*.yaml')))})")
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
    except UnicodeDecodeError as exc:
        line = exc.object[: exc.start].count(b"\n") + 1
        raise ConfigError(f"{path}:{line}: not UTF-8 text (byte 0x{exc.object[exc.start]:02x}); save the recipe as UTF-8") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f":{mark.line + 1}" if mark else ""
        raise ConfigError(f"{path}{where}: invalid YAML ({getattr(exc, 'problem', exc)})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: a recipe must be a mapping at the top level")
    return data


def _resolve_base(base: str, near: Path) -> Path:
    for candidate in (near.parent / base, RECIPES_DIR / base):
        if candidate.is_file():
            return candidate
    raise ConfigError(f"{near}: base recipe '{base}' not found next to it or in {RECIPES_DIR}")


def _load_chain(path: Path, seen: tuple[Path, ...] = ()) -> DictConfig:
    path = path.resolve()
    if path in seen:
        raise ConfigError(f"{path}: circular 'base' chain ({' -> '.join(p.name for p in seen)})")
    data = _read_yaml(path)
    base = data.pop("base", None)
    node = OmegaConf.create(data)
    if base is None:
        return node
    return _merge_child(_load_chain(_resolve_base(str(base), path), (*seen, path)), node)


def _validate(node: DictConfig, origin: str) -> DictConfig:
    try:  # the schema's default nodes are inherited like a base recipe's
        return _merge_child(OmegaConf.structured(Recipe), node)
    except OmegaConfBaseException as exc:
        raise ConfigError(_describe(exc, origin)) from None


def _describe(exc: OmegaConfBaseException, origin: str) -> str:
    key = getattr(exc, "full_key", "") or ""
    msg = str(exc).splitlines()[0]
    leaf = key.split(".")[-1] if key else ""
    if "not in" in msg and key:
        parent = key.rsplit(".", 1)[0] if "." in key else ""
        section = _section_keys(parent)
        return f"{origin}: unknown key '{key}'.{close_match(leaf, section)} Valid keys under '{parent or '<top>'}': {', '.join(section)}."
    return f"{origin}: invalid value at '{key}': {msg}"


def _section_keys(dotted: str) -> list[str]:
    node: Any = OmegaConf.structured(Recipe)
    for part in [p for p in dotted.split(".") if p]:
        node = node.get(part) if isinstance(node, DictConfig) else None
    return list(node.keys()) if isinstance(node, DictConfig) else []


def parse_value(text: str) -> Any:
    """A CLI value, parsed as YAML (``3`` -> int, ``[a,b]`` -> list, ``null`` -> None)."""
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError:
        return text


def split_top_level(text: str) -> list[str]:
    """Split ``a,[b,c],d`` on commas outside brackets."""
    parts, depth, cur = [], 0, ""
    for ch in text:
        if ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        if ch == "," and depth == 0:
            parts.append(cur)
            cur = ""
        else:
            cur += ch
    parts.append(cur)
    return parts


def _parse_override(item: str, origin: str) -> tuple[str, str]:
    key, eq, value = item.partition("=")
    if not eq or not key:
        raise ConfigError(f"{origin}: override '{item}' must look like key=value")
    return key.strip(), value


def apply_overrides(node: DictConfig, overrides: list[str], origin: str = "command line") -> DictConfig:
    for item in overrides:
        key, value = _parse_override(item, origin)
        try:
            assign(node, key, parse_value(value))
        except OmegaConfBaseException as exc:
            raise ConfigError(_describe(exc, origin)) from None
    return node


def load_recipe(path: str | Path, overrides: list[str] | None = None) -> DictConfig:
    """Load, inherit, validate and override a recipe (not yet swept)."""
    path = Path(path)
    node = _validate(_load_chain(path), str(path))
    _open_components(node)
    apply_overrides(node, overrides or [])
    check_values(node, f"{path} (with overrides)" if overrides else str(path))
    return node


def check_values(node: DictConfig, origin: str) -> None:
    """Resolve every interpolation and check every value against the schema's ranges, naming the key."""
    refuse_env(node, origin)
    try:
        values = OmegaConf.to_container(node, resolve=True)
    except OmegaConfBaseException as exc:
        raise ConfigError(_describe(exc, origin)) from None
    check_bounds(values, Recipe, origin)
    _check_structure(values, origin)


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


def head_nodes(heads: list[Any] | None) -> list[dict[str, Any]]:
    """``[fracture, {name: contact, weight: 0.1}]`` -> component nodes."""
    return [{"name": item} if isinstance(item, str) else dict(item) for item in heads or []]


def _check_structure(values: dict[str, Any], origin: str) -> None:
    ev, model = values.get("eval") or {}, values.get("model") or {}
    if not ev.get("registrar"):
        return
    why = missing_structure(str(ev.get("registrar_labels", "predicted")), {str(node.get("name")) for node in head_nodes(model.get("heads"))})
    if why:
        raise ConfigError(f"{origin}: {why}: add it to model.heads, or set eval.registrar=null (flow only) or eval.registrar_labels=none")


def sweep_axes(recipe: DictConfig, multi: list[str] | None = None) -> dict[str, list[Any]]:
    axes: dict[str, list[Any]] = {}
    for key, values in (recipe.get("sweep") or {}).items():
        plain = OmegaConf.to_container(values) if isinstance(values, (ListConfig, DictConfig)) else values
        axes[str(key)] = list(plain) if isinstance(plain, list) else [plain]
    for item in multi or []:
        key, value = _parse_override(item, "-m")
        axes[key] = [parse_value(v) for v in split_top_level(value)]
    return axes


@dataclass
class SweepPoint:
    overrides: dict[str, Any]
    recipe: DictConfig

    @property
    def label(self) -> str:
        return point_label(self.overrides)


def format_value(value: Any) -> str:
    if isinstance(value, list):
        return "+".join(format_value(v) for v in value) or "none"
    if isinstance(value, dict):  # a component by its name; a plain section by what it sets
        return str(value["name"]) if "name" in value else "+".join(f"{k}={format_value(v)}" for k, v in value.items()) or "-"
    return str(value)


def point_label(overrides: dict[str, Any]) -> str:
    if not overrides:
        return "default"
    return ",".join(f"{k.split('.')[-1]}={format_value(v)}" for k, v in overrides.items()).replace("/", "_")


def expand(recipe: DictConfig, multi: list[str] | None = None) -> list[SweepPoint]:
    """The sweep points of a recipe; a recipe without a sweep is one point."""
    axes = sweep_axes(recipe, multi)
    points = []
    for combo in itertools.product(*axes.values()):
        overrides = dict(zip(axes.keys(), combo))
        node = OmegaConf.create(OmegaConf.to_container(recipe, resolve=False))
        node = _validate(node, "sweep")
        _open_components(node)
        for key, value in overrides.items():
            try:
                assign(node, key, value)
            except OmegaConfBaseException as exc:
                raise ConfigError(_describe(exc, "sweep")) from None
        node.sweep = {}
        check_values(node, f"sweep point {point_label(overrides)}")
        points.append(SweepPoint(overrides, node))
    return points


def to_yaml(node: DictConfig) -> str:
    return OmegaConf.to_yaml(node, resolve=True)
