"""Plugin discovery: build the pluggy manager, load entry points, fill the registry.

Built-in components live in the ``plugins/`` packages and are declared as entry points of the
``sare`` distribution itself, so they are found exactly like third-party plugins.
``SARE_DISABLE_PLUGIN_AUTOLOAD=1`` skips entry points of every other distribution;
``--plugins-dir DIR`` (or ``SARE_PLUGINS_DIR``) registers each ``*.py`` file in DIR.

There is no process-wide plugin set: :func:`load_plugins` returns a fresh one, which the CLI
builds once per command and passes to everything that builds components.
"""

from __future__ import annotations

import importlib.metadata as md
import importlib.util
import os
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType

import pluggy

from sare import hookspecs
from sare.errors import ConfigError, SareError
from sare.registry import Entry, Registry

GROUP = "sare"
#: the framework's own distribution (the import package is ``sare``; "sare" on the package index is another project)
SELF_DIST = "sare-reassembly"


@dataclass
class PluginInfo:
    name: str
    dist: str
    version: str
    error: str | None = None


@dataclass
class Plugins:
    """The plugin manager together with the registry it produced."""

    manager: pluggy.PluginManager
    registry: Registry
    info: dict[str, PluginInfo] = field(default_factory=dict)
    plugins_dir: str | None = None  # the ``--plugins-dir`` it was loaded with (worker processes reload it)


def get_plugin_manager() -> pluggy.PluginManager:
    pm = pluggy.PluginManager(GROUP)
    pm.add_hookspecs(hookspecs)
    return pm


def canonical_name(name: str) -> str:
    """A distribution name as the package index compares them (PEP 503: ``Sare_Reassembly`` is ``sare-reassembly``)."""
    return re.sub(r"[-_.]+", "-", name).lower()


def _entry_points() -> list[tuple[md.EntryPoint, md.Distribution]]:
    found = []
    for dist in md.distributions():
        for ep in dist.entry_points:
            if ep.group == GROUP:
                found.append((ep, dist))
    return sorted(found, key=lambda pair: (canonical_name(pair[1].metadata["Name"]) != SELF_DIST, pair[0].name))


def _module_from_path(path: Path) -> ModuleType:
    name = f"sare_local_plugin_{path.stem}"
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise ConfigError(f"cannot load plugin file {path}")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
    except Exception as exc:  # the user's own file: one line naming it, not a traceback
        del sys.modules[name]
        first = (str(exc).splitlines() or [""])[0]
        raise ConfigError(f"plugin file {path} failed to load ({type(exc).__name__}: {first}); fix it or move it out of --plugins-dir") from None
    return module


def load_plugins(
    plugins_dir: str | os.PathLike[str] | None = None,
    extra: tuple[object, ...] = (),
    autoload: bool | None = None,
) -> Plugins:
    """Discover plugins and return the manager and the filled registry.

    ``extra`` are plugin objects registered after the entry points (tests use this).
    """
    pm = get_plugin_manager()
    if autoload is None:
        autoload = os.environ.get("SARE_DISABLE_PLUGIN_AUTOLOAD", "") in ("", "0")
    info: dict[str, PluginInfo] = {}
    for ep, dist in _entry_points():
        dist_name = dist.metadata["Name"]
        if not autoload and canonical_name(dist_name) != SELF_DIST:
            continue
        if pm.has_plugin(ep.name):
            continue
        try:
            module = ep.load()
        except Exception as exc:  # a broken plugin must not break every command
            info[ep.name] = PluginInfo(ep.name, dist_name, dist.version, error=f"{type(exc).__name__}: {exc}")
            continue
        pm.register(module, name=ep.name)
        info[ep.name] = PluginInfo(ep.name, dist_name, dist.version)
    plugins_dir = plugins_dir or os.environ.get("SARE_PLUGINS_DIR") or None
    if plugins_dir:
        directory = Path(plugins_dir)
        if not directory.is_dir():
            raise ConfigError(f"--plugins-dir {directory}: not a directory")
        for path in sorted(directory.glob("*.py")):
            pm.register(_module_from_path(path), name=f"local:{path.stem}")
            info[f"local:{path.stem}"] = PluginInfo(f"local:{path.stem}", str(path), "local")
    for obj in extra:
        name = getattr(obj, "__name__", type(obj).__name__)
        pm.register(obj, name=name)
        info[name] = PluginInfo(name, "in-process", "local")
    try:
        pm.check_pending()
    except pluggy.PluginValidationError as exc:
        raise SareError(f"plugin error: {exc}") from None
    registry = Registry()
    for impl in pm.hook.register_components.get_hookimpls():
        plugin_name = pm.get_name(impl.plugin) or "?"
        meta = info.get(plugin_name, PluginInfo(plugin_name, "?", "?"))

        def register(kind: str, name: str, target: object, description: str = "", _m: PluginInfo = meta) -> None:
            registry.add(Entry(kind, name, target, _m.name, f"{_m.dist} {_m.version}", description))  # type: ignore[arg-type]

        impl.function(register=register) if "register" in impl.argnames else impl.function()
    return Plugins(pm, registry, info, str(plugins_dir) if plugins_dir else None)
