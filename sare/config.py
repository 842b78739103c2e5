"""Loading recipes: YAML files composed with OmegaConf, checked against the schema
(:mod:`sare.recipe_schema`); the sweep's points are expanded by :mod:`sare.sweep_points`.

- ``base: other.yaml`` inherits (path relative to the recipe, then the bundled ``recipes/``);
  the recipe's own keys win, lists replace. A component node naming another component replaces
  the inherited node; one naming the same component merges into it (:func:`assign`: the same
  rule for CLI overrides and sweep points).
- CLI overrides are OmegaConf dotlists (``train.lr=1e-3``).
- ``sweep:`` maps dotted keys to lists of values; ``-m key=a,b`` on the CLI adds to it with the same
  meaning (:func:`sweep_axes`).
- Fixed sections are typed by :class:`~sare.recipe_schema.Recipe`; component nodes (``{name: ...,
  **params}``) stay open here and are validated by :meth:`sare.registry.Registry.build` against each
  component's signature.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml
from omegaconf import DictConfig, ListConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from sare.envrefs import refuse_env
from sare.errors import ConfigError, close_match
from sare.recipe_schema import Recipe
from sare.recipe_slots import BY_KEY, SLOTS, head_nodes, node_name
from sare.settings import missing_structure
from sare.value_ranges import check_bounds

RECIPES_DIR = Path(__file__).resolve().parent.parent / "recipes"

#: keys whose contents the recipe schema leaves open: component nodes (validated when resolved,
#: see :mod:`sare.recipe_slots`) and the sweep axes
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


def fresh_copy(recipe: DictConfig, origin: str) -> DictConfig:
    """An independent, validated copy of ``recipe`` that values can be assigned to (a sweep point)."""
    node = _validate(OmegaConf.create(OmegaConf.to_container(recipe, resolve=False)), origin)
    _open_components(node)
    return node


def assign_all(node: DictConfig, values: dict[str, Any], origin: str) -> None:
    """:func:`assign` each dotted key of ``values``; a bad key is a one-line error naming ``origin``."""
    for key, value in values.items():
        try:
            assign(node, key, value)
        except OmegaConfBaseException as exc:
            raise ConfigError(_describe(exc, origin)) from None


def to_yaml(node: DictConfig) -> str:
    return OmegaConf.to_yaml(node, resolve=True)
