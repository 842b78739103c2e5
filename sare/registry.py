"""The component registry: (kind, name) -> lazily imported factory.

Plugins fill it through the ``register_components(register)`` hook (see :mod:`sare.hookspecs`).
Entries hold an import string (``"pkg.module:Class"``) so listing components imports nothing heavy;
the class is imported on first :meth:`Registry.build`.

A component's config schema is its constructor signature: every annotated keyword parameter
that the caller does not supply at build time is a recipe key. :meth:`Registry.build` validates
the recipe node against that schema in OmegaConf struct mode, so a typo reports the full key and
a close match. A parameter annotated ``Annotated[float, Bounds(ge=0, le=1)]`` is checked against
its bounds. A parameter annotated with a kind's interface (``assembly: Assembly = "greedy"``) is a
nested component: it takes a node (``{name: ..., **params}`` or a bare name) that is resolved and
built the same way, recursively.
"""

from __future__ import annotations

import dataclasses
import importlib
import inspect
import math
import sys
import typing
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any

from sare.errors import ConfigError, DuplicateComponentError, UnknownComponentError, close_match
from sare.kinds import KIND_NAMES  # the core's kinds; plugins may register further kinds


@dataclass(frozen=True)
class Entry:
    """One registered component."""

    kind: str
    name: str
    target: str | Callable[..., Any]
    provider: str
    version: str
    description: str = ""

    def load(self) -> Callable[..., Any]:
        """Import and return the factory (usually a class)."""
        if not isinstance(self.target, str):
            return self.target
        module, _, qualname = self.target.partition(":")
        try:
            obj: Any = importlib.import_module(module)
            for part in qualname.split("."):
                obj = getattr(obj, part)
        except (ImportError, AttributeError) as exc:
            raise ConfigError(
                f"{self.kind} '{self.name}' from plugin '{self.provider}' cannot be imported "
                f"({self.target}): {exc}"
            ) from exc
        return obj

    @property
    def implementation(self) -> str:
        if isinstance(self.target, str):
            return self.target
        return f"{self.target.__module__}:{self.target.__qualname__}"


@dataclass
class Registry:
    """Typed lookup over everything the plugins registered."""

    entries: dict[tuple[str, str], Entry] = field(default_factory=dict)

    def add(self, entry: Entry) -> None:
        key = (entry.kind, entry.name)
        if key in self.entries:
            other = self.entries[key]
            raise DuplicateComponentError(
                f"{entry.kind} '{entry.name}' is registered twice: by plugin '{other.provider}' "
                f"({other.implementation}) and by plugin '{entry.provider}' ({entry.implementation}); "
                "rename one of them."
            )
        self.entries[key] = entry

    def kinds(self) -> list[str]:
        extra = sorted({k for k, _ in self.entries} - set(KIND_NAMES))
        return list(KIND_NAMES) + extra

    def names(self, kind: str) -> list[str]:
        return sorted(name for k, name in self.entries if k == kind)

    def __iter__(self) -> Iterator[Entry]:
        return iter(sorted(self.entries.values(), key=lambda e: (e.kind, e.name)))

    def get(self, kind: str, name: str, key: str | None = None) -> Entry:
        try:
            return self.entries[(kind, name)]
        except KeyError:
            raise UnknownComponentError(kind, name, self.names(kind), key=key) from None

    def resolve(self, kind: str, node: Mapping[str, Any] | Any, key: str, runtime: typing.Iterable[str] = ()) -> Resolved:
        """Name -> entry -> validated parameters, defaults filled in: the one resolution that
        building, validation, the train key and the eval fingerprint share.

        ``node`` is ``{name: ..., **params}`` (a dict, DictConfig or bare name); ``key`` is its
        dotted path in the recipe, used in error messages; ``runtime`` names the constructor
        arguments the caller supplies (they are not recipe keys).
        """
        params = _to_dict(node, key)
        name = params.pop("name", None)
        if not isinstance(name, str):
            raise ConfigError(f"'{key}' needs a 'name' naming a registered {kind} (see `sare plugins`).")
        entry = self.get(kind, name, key=f"{key}.name")
        factory = entry.load()
        params = validate_params(factory, params, key, exclude=runtime)
        for pname, sub in nested_kinds(factory).items():
            if params.get(pname) is not None:
                params[pname] = self.resolve(sub, params[pname], f"{key}.{pname}").node
        return Resolved(entry, factory, params)

    def build(self, kind: str, node: Mapping[str, Any] | Any, key: str, **runtime: Any) -> Any:
        """Build the component a recipe node names (see :meth:`resolve`).

        ``runtime`` are constructor arguments the caller offers (e.g. widths that follow from
        other components, a reader's root and split); the component gets those its constructor
        names.
        """
        resolved = self.resolve(kind, node, key, runtime.keys())
        offered = {k: v for k, v in runtime.items() if resolved.accepts(k)}
        params = dict(resolved.params)
        for pname, sub in nested_kinds(resolved.factory).items():
            if params.get(pname) is not None:
                params[pname] = self.build(sub, params[pname], f"{key}.{pname}")
        try:
            obj = resolved.factory(**params, **offered)
        except (ValueError, TypeError) as exc:
            raise ConfigError(f"cannot build {kind} '{resolved.entry.name}' at '{key}': {exc}") from exc
        from sare.interfaces import check_interface

        check_interface(kind, obj, resolved.entry.name)
        return obj


@dataclass(frozen=True)
class Resolved:
    """A recipe node resolved against the registry."""

    entry: Entry
    factory: Callable[..., Any]
    params: dict[str, Any]  # validated, every default filled in

    @property
    def node(self) -> dict[str, Any]:
        """The complete node: ``{name: ..., **params}``."""
        return {"name": self.entry.name, **self.params}

    def accepts(self, argument: str) -> bool:
        """Whether the constructor takes ``argument`` (by name or through ``**kwargs``)."""
        target = self.factory.__init__ if inspect.isclass(self.factory) else self.factory  # type: ignore[misc]
        parameters = inspect.signature(target).parameters
        return argument in parameters or any(p.kind is p.VAR_KEYWORD for p in parameters.values())


def _to_dict(node: Any, key: str) -> dict[str, Any]:
    from omegaconf import DictConfig, OmegaConf

    if isinstance(node, str):
        return {"name": node}
    if isinstance(node, DictConfig):
        return dict(OmegaConf.to_container(node, resolve=True))  # type: ignore[arg-type]
    if isinstance(node, Mapping):
        return dict(node)
    raise ConfigError(f"'{key}' must be a mapping with a 'name' key, got {type(node).__name__}.")


def _hints(factory: Callable[..., Any]) -> dict[str, Any]:
    """The factory's parameter annotations, ``Annotated`` metadata kept."""
    target = factory.__init__ if inspect.isclass(factory) else factory  # type: ignore[misc]
    return typing.get_type_hints(target, include_extras=True)


def _bare(annotation: Any) -> Any:
    """``X`` of ``Annotated[X, ...]``."""
    return typing.get_args(annotation)[0] if typing.get_origin(annotation) is typing.Annotated else annotation


def _interface_kind(annotation: Any) -> str | None:
    """The kind whose interface ``annotation`` (or ``X | None``) names, if any."""
    interfaces = sys.modules.get("sare.interfaces")  # a factory annotated with an interface has imported it
    if interfaces is None:
        return None
    kinds = {base: kind for kind, base in interfaces.INTERFACES.items()}
    bare = _bare(annotation)
    return next((kinds[c] for c in (bare, *typing.get_args(bare)) if isinstance(c, type) and c in kinds), None)


def nested_kinds(factory: Callable[..., Any]) -> dict[str, str]:
    """Parameter -> kind, for the factory's parameters that are nested components."""
    found = {pname: _interface_kind(annotation) for pname, annotation in _hints(factory).items()}
    return {pname: kind for pname, kind in found.items() if kind is not None}


def _constraints(annotation: Any) -> list[Any]:
    """The value checks in ``Annotated[X, ...]`` metadata (objects with ``problem(value)``)."""
    if typing.get_origin(annotation) is not typing.Annotated:
        return []
    return [m for m in annotation.__metadata__ if callable(getattr(m, "problem", None))]


def config_schema(factory: Callable[..., Any], exclude: typing.Iterable[str] = ()) -> type:
    """A dataclass mirroring the factory's keyword parameters (minus ``exclude``); a nested
    component's field takes any node (the registry resolves it)."""
    excluded = set(exclude)
    target = factory.__init__ if inspect.isclass(factory) else factory  # type: ignore[misc]
    hints = {p: Any if _interface_kind(a) else _bare(a) for p, a in _hints(factory).items()}
    fields: list[tuple[str, Any, Any]] = []
    for pname, param in inspect.signature(target).parameters.items():
        if pname in ("self",) or pname in excluded:
            continue
        if param.kind in (param.VAR_POSITIONAL, param.VAR_KEYWORD):
            continue
        annotation = hints.get(pname, Any)
        if param.default is inspect.Parameter.empty:
            fields.append((pname, annotation, dataclasses.field()))
        elif isinstance(param.default, (list, dict)):
            default = param.default
            fields.append((pname, annotation, dataclasses.field(default_factory=lambda d=default: d)))
        else:
            fields.append((pname, annotation, dataclasses.field(default=param.default)))
    # dataclasses need the parameters without defaults first (keyword-only ones may follow defaults)
    fields.sort(key=lambda f: f[2].default is not dataclasses.MISSING or f[2].default_factory is not dataclasses.MISSING)
    name = getattr(factory, "__name__", "Component") + "Config"
    return dataclasses.make_dataclass(name, fields)


def validate_params(
    factory: Callable[..., Any], params: dict[str, Any], key: str, exclude: typing.Iterable[str] = ()
) -> dict[str, Any]:
    """Check ``params`` against the factory's schema; return typed keyword arguments."""
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    schema = config_schema(factory, exclude)
    known = [f.name for f in dataclasses.fields(schema)]
    for pname in params:
        if pname not in known:
            raise ConfigError(
                f"unknown key '{key}.{pname}'.{close_match(pname, known)} "
                f"Valid keys: {', '.join(['name', *known])}."
            )
    try:
        merged = OmegaConf.merge(OmegaConf.structured(schema), params)
        out = OmegaConf.to_container(merged, resolve=True, throw_on_missing=True)
    except OmegaConfBaseException as exc:
        bad = getattr(exc, "full_key", None) or getattr(exc, "key", None) or ""
        msg = str(exc).splitlines()[0]
        where = f"{key}.{bad}" if bad else key
        raise ConfigError(f"invalid value at '{where}': {msg}") from None
    assert isinstance(out, dict)
    for pname, annotation in _hints(factory).items():
        for constraint in _constraints(annotation) if out.get(pname) is not None else ():
            problem = constraint.problem(out[pname])
            if problem:
                raise ConfigError(f"invalid value at '{key}.{pname}': {problem}, got {out[pname]!r}")
    nan = [n for n, v in out.items() if isinstance(v, float) and math.isnan(v)]
    if nan:  # passes every `x < 0` check a constructor makes, then poisons what it computes
        raise ConfigError(f"invalid value at '{key}.{nan[0]}': NaN is not a number; give a finite value")
    # tuples were listified by to_container; restore declared tuple types
    for f in dataclasses.fields(schema):
        origin = typing.get_origin(f.type)
        if origin is tuple and isinstance(out.get(f.name), list):
            out[f.name] = tuple(out[f.name])
    return out  # type: ignore[return-value]
