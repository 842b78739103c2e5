"""What identifies a component's code in the train key and the eval fingerprint.

A recipe node names a component; the code behind the name changes when its distribution is
upgraded (the version says so) or, in a source tree, whenever a file is edited, with the version
unchanged. So a component's identity is its implementation and its distribution's version, plus,
where the code is a source tree (a distribution installed editable, a ``--plugins-dir`` file, a
module outside any installed distribution), a digest of its package's Python files. A regular
(wheel) install is identified by its version alone: its files change only with it.
"""

from __future__ import annotations

import functools
import hashlib
import importlib
import importlib.metadata as md
import json
import sys
from pathlib import Path

from sare.registry import Entry

#: the core package: a component defined inside it is identified by its own module file, not by
#: every file of the framework (those are not the component's code)
CORE = "sare"


def code_identity(entry: Entry) -> dict[str, str]:
    """``{implementation, version[, source]}`` of a registered component."""
    out = {"implementation": entry.implementation, "version": entry.version}
    digest = source_digest(entry.implementation)
    if digest is not None:
        out["source"] = digest
    return out


def source_digest(implementation: str) -> str | None:
    """Digest of the Python files of the package ``implementation`` (``pkg.module:Class``) lives
    in, when that package is a source tree; None for a regular install or code without files."""
    module_name = implementation.partition(":")[0]
    top = module_name.split(".")[0]
    try:
        module = importlib.import_module(top if top != CORE else module_name)
    except ImportError:
        return None
    files = _python_files(module)
    if not files or not _source_tree(top, files[0]):
        return None
    return _digest(tuple((str(f), f.stat().st_mtime_ns, f.stat().st_size) for f in files))


def _python_files(module: object) -> list[Path]:
    paths = getattr(module, "__path__", None)
    if paths is not None:  # a package: every module in it
        return sorted({f for p in paths for f in Path(p).rglob("*.py")})
    file = getattr(module, "__file__", None)
    return [Path(file)] if file and str(file).endswith(".py") else []


@functools.cache
def _digest(stats: tuple[tuple[str, int, int], ...]) -> str:
    """sha256 over the files' names (relative to the first one's folder) and contents; cached by
    (path, mtime, size), so an unchanged tree is read once per process."""
    root = Path(stats[0][0]).parent
    h = hashlib.sha256()
    for path, _, _ in stats:
        name = Path(path).relative_to(root) if Path(path).is_relative_to(root) else Path(path).name
        h.update(str(name).encode() + b"\0" + Path(path).read_bytes() + b"\0")
    return h.hexdigest()[:16]


def _source_tree(top: str, file: Path) -> bool:
    """Whether ``file`` of top-level package ``top`` is source: not a file a regular install put
    there (listed in its distribution's RECORD, not marked editable). An editable install, an
    in-tree checkout (its ``*.egg-info`` beside the code), a ``--plugins-dir`` file and an
    in-process plugin are source."""
    where = tuple(sys.path)  # the installed set is read once per search path
    return not any(installed(name, str(file.resolve()), where) for name in _distributions(where).get(top, ()))


@functools.lru_cache(maxsize=8)
def _distributions(where: tuple[str, ...]) -> dict[str, list[str]]:
    return md.packages_distributions()


@functools.lru_cache(maxsize=256)
def installed(dist: str, file: str, where: tuple[str, ...] = ()) -> bool:
    """Whether distribution ``dist`` is a regular install that put ``file`` there; ``where`` (the
    search path) keys the cache."""
    try:
        found = md.distribution(dist)
    except md.PackageNotFoundError:
        return False
    if editable(found) or not found.read_text("RECORD"):  # an egg-info checkout lists no installed files
        return False
    base = Path(str(found.locate_file(""))).resolve()
    return any(str((base / f).resolve()) == file for f in found.files or ())


def editable(dist: md.Distribution) -> bool:
    """Whether ``dist`` is installed editable (PEP 610 ``direct_url.json``)."""
    text = dist.read_text("direct_url.json")
    try:
        return bool(text and json.loads(text).get("dir_info", {}).get("editable"))
    except (ValueError, AttributeError):
        return False
