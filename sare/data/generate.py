"""Generate a fractured-object dataset in the Breaking Bad folder layout.

    out/<subset>/<Category>/<object>/fractured_<k>/piece_<i>.obj
    out/data_split/<subset>.train.txt, <subset>.val.txt   (object paths relative to out)
    out/meta.json                                          (generator settings)

Object ``i`` is family ``families[i % len(families)]`` (:class:`~sare.data.shapes.ShapeSpace`;
default the eight classic :data:`~sare.data.shapes.FAMILIES`) drawn from ``rng([seed, i])``; its
fracture ``k`` draws K in ``pieces`` and a fracture seed from ``[seed, i, k]``, so any object
is reproducible on its own. Each fracture folder is written to a temporary folder and renamed,
so an interrupted run never leaves a complete-looking partial folder; a rerun skips the
fractures that exist and writes the rest (more objects or fractures extend a root; other
settings are refused). The split is at object level. Callers that may run beside another
writer of the same root hold its lock (:func:`sare.locking.hold`), as ``sare data generate`` and
the data stage do.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sare.data.mesh_io import save_mesh
from sare.data.shapes import FAMILIES, ShapeSpace, category
from sare.errors import SareError
from sare.progress import PROGRESS_SECONDS
from sare.progress import progress as report_progress
from sare.registry import Registry
from sare.value_ranges import folder_name_problem

#: redraws of K for one fracture when the fracturer cannot meet its constraints
K_REDRAWS = 5
_IGNORED_FOR_RESUME = ("objects", "fractures")
#: the random stream of the object-level train/val split (``rng([seed, i, SPLIT_STREAM])``)
SPLIT_STREAM = 7919


@dataclass
class GenerateSummary:
    objects: int
    fractures_written: int
    fractures_skipped: int
    train: int
    val: int
    refused: tuple[str, ...] = ()  # --mesh inputs left out, one line each
    repaired: tuple[str, ...] = ()  # --mesh inputs made watertight: "path: what was done"


def object_path(subset: str, index: int, families: Sequence[str] = FAMILIES) -> str:
    """Path of object ``index`` relative to the dataset root, e.g. ``everyday/Vase/vase_003``."""
    family = families[index % len(families)]
    return f"{subset}/{category(family)}/{family}_{index:03d}"


def _fracture_seed(seed: int, index: int, k: int, redraw: int) -> tuple[int, int]:
    rng = np.random.default_rng([seed, index, k, redraw])
    return int(rng.integers(0, 2**31 - 1)), int(rng.integers(0, 2**31 - 1))


def _split(names: list[str], seed: int, val_fraction: float) -> tuple[list[str], list[str]]:
    """Object-level split: the round(val_fraction * n) objects with the lowest stable score are val."""
    if not names:
        return [], []
    score = [np.random.default_rng([seed, i, SPLIT_STREAM]).random() for i in range(len(names))]
    n_val = int(round(val_fraction * len(names)))
    if val_fraction > 0 and len(names) >= 2:
        n_val = min(max(n_val, 1), len(names) - 1)
    val = {names[i] for i in np.argsort(score, kind="stable")[:n_val]}
    return sorted(n for n in names if n not in val), sorted(val)


def _write_text(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    tmp.write_text(text)
    os.replace(tmp, path)


def _check_meta(out: Path, meta: dict[str, Any]) -> None:
    """Refuse to resume ``out`` with settings other than those it was generated with (naming the
    keys); more objects or fractures extend it. A root with no fracture written yet (a failed first
    run) takes the new settings."""
    path = out / "meta.json"
    if not path.exists():
        return
    try:
        old = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise SareError(f"{path} is unreadable ({exc}); delete it or use a new --out") from None
    diff = [k for k in dict.fromkeys([*meta, *old]) if k not in _IGNORED_FOR_RESUME and old.get(k) != meta.get(k)]  # optional keys too
    if isinstance(old.get("fractures"), int) and meta.get("fractures", old["fractures"]) < old["fractures"]:
        diff.append("fractures")  # the readers would still find the extra fracture folders
    if diff and any(out.glob("*/*/*/fractured_*")):
        raise OtherSettingsError(out, ", ".join(f"{k}={old.get(k)!r}, now {meta.get(k)!r}" for k in diff))


class OtherSettingsError(SareError):
    """``out`` holds fractures generated with other settings (``differences`` names them)."""

    def __init__(self, out: Path, differences: str):
        self.out, self.differences = out, differences
        super().__init__(f"{out} was generated with other settings ({differences}); rerun with the same settings to resume, or use a new --out")


def _remove_temporaries(out: Path) -> None:
    """Remove the ``.<name>.tmp<pid>`` files and folders that interrupted runs left (the caller
    holds the root's lock, so none belongs to a live writer)."""
    for pattern in (".*.tmp*", "data_split/.*.tmp*", "*/*/*/.*.tmp*"):
        for stale in out.glob(pattern):
            if stale.is_dir():
                shutil.rmtree(stale, ignore_errors=True)
            else:
                stale.unlink(missing_ok=True)


def _write_fracture(folder: Path, pieces: list[Any]) -> None:
    folder.parent.mkdir(parents=True, exist_ok=True)
    for stale in folder.parent.glob(f".{folder.name}.tmp*"):  # left by an interrupted run
        shutil.rmtree(stale, ignore_errors=True)
    tmp = folder.with_name(f".{folder.name}.tmp{os.getpid()}")
    tmp.mkdir()
    for i, piece in enumerate(pieces):
        save_mesh(piece, tmp / f"piece_{i}.obj")
    os.replace(tmp, folder)


def _check_settings(pieces: tuple[int, int], fractures: int, val_fraction: float, subset: str, all_val: bool) -> tuple[int, int]:
    """Validate the settings both generators share; returns the pieces range. ``all_val``:
    a split may hold every object out (a mesh collection used as a held-out set)."""
    lo, hi = int(pieces[0]), int(pieces[1])
    if fractures < 1:
        raise SareError(f"need fractures >= 1, got {fractures}")
    if not 2 <= lo <= hi:
        raise SareError(f"pieces range must satisfy 2 <= A <= B, got {lo}-{hi}")
    if not (0 <= val_fraction <= 1 if all_val else 0 <= val_fraction < 1):
        raise SareError(f"val_fraction must be in [0, {'1]' if all_val else '1)'}, got {val_fraction}")
    if folder_name_problem(subset):
        raise SareError(f"subset {folder_name_problem(subset)}, got {subset!r}")
    return lo, hi


def _fracturer(fracturer: Mapping[str, Any] | None, registry: Registry, most: int) -> tuple[dict[str, Any], Any]:
    """The fracturer node (default voronoi) and the component ``registry`` builds from it, which
    must break into ``most`` pieces if it has a limit (checked before anything is written)."""
    node = dict(fracturer or {"name": "voronoi"})
    breaker = registry.build("fracturer", node, key="data.fracturer")
    limit = getattr(breaker, "max_pieces", None)
    if isinstance(limit, int) and most > limit:
        raise SareError(f"pieces up to {most}, but fracturer '{node['name']}' breaks into at most max_pieces={limit}; lower --pieces "
                        f"(data.generate.pieces), or raise the limit: --max-pieces {most} (data.generate.fracturer.max_pieces in a recipe)")
    return node, breaker


def generate_dataset(
    out: Path,
    objects: int,
    pieces: tuple[int, int],
    fractures: int,
    seed: int,
    subset: str = "everyday",
    fracturer: Mapping[str, Any] | None = None,
    val_fraction: float = 0.2,
    progress: bool = True,
    meshes: Sequence[str | os.PathLike[str]] | None = None,
    shapes: Mapping[str, Any] | None = None,
    *,
    registry: Registry,
    progress_seconds: float = PROGRESS_SECONDS,
) -> GenerateSummary:
    """Write (or complete) a Breaking-Bad-layout dataset under ``out``; see the module docstring.

    ``fracturer`` is a recipe node (default ``{"name": "voronoi"}``) built through ``registry``
    (the run's plugin set).
    ``meshes``: fracture these mesh files / folders instead of ``objects`` procedural shapes
    (:func:`generate_from_meshes`). ``shapes``: a :meth:`ShapeSpace.from_node` node (families,
    stretch, random_up) for the procedural objects. ``progress``: a bar in a terminal, else a line
    every ``progress_seconds``.
    """
    if seed < 0:
        raise SareError(f"seed must be >= 0, got {seed}")
    if meshes:
        return generate_from_meshes(out, meshes, pieces, fractures, seed, subset, fracturer, val_fraction, progress, registry=registry,
                                    progress_seconds=progress_seconds)
    if objects < 1:
        raise SareError(f"need objects >= 1, got {objects}")
    lo, hi = _check_settings(pieces, fractures, val_fraction, subset, all_val=False)
    node, breaker = _fracturer(fracturer, registry, hi)
    space = ShapeSpace.from_node(shapes)
    out = Path(out)
    meta = {
        "generator": "sare.data.generate",
        "objects": objects,
        "pieces": [lo, hi],
        "fractures": fractures,
        "seed": seed,
        "subset": subset,
        "fracturer": node,
        "val_fraction": val_fraction,
        "families": list(space.families),
        **({"stretch": space.stretch} if space.stretch else {}),
        **({"random_up": True} if space.random_up else {}),
    }
    _check_meta(out, meta)
    with _undone_on_failure(out):
        return _generate_shapes(out, meta, objects, fractures, seed, subset, val_fraction, progress, progress_seconds, space, breaker, lo, hi)


def _generate_shapes(out: Path, meta: dict[str, Any], objects: int, fractures: int, seed: int, subset: str, val_fraction: float, progress: bool,
                     progress_seconds: float, space: ShapeSpace, breaker: Any, lo: int, hi: int) -> GenerateSummary:
    out.mkdir(parents=True, exist_ok=True)
    _remove_temporaries(out)
    _write_text(out / "meta.json", json.dumps(meta, indent=2) + "\n")
    written = skipped = 0
    names = [object_path(subset, i, space.families) for i in range(objects)]
    todo = [(i, k) for i in range(objects) for k in range(fractures)]
    with report_progress("fracturing", len(todo), progress, progress_seconds) as bar:
        mesh_cache: dict[int, Any] = {}
        for i, k in todo:
            folder = out / names[i] / f"fractured_{k}"
            if folder.is_dir():
                skipped += 1
            else:
                if i not in mesh_cache:
                    mesh_cache.clear()
                    mesh_cache[i] = space.draw(i, np.random.default_rng([seed, i]))
                _write_fracture(folder, _fracture(breaker, mesh_cache[i], names[i], seed, i, k, lo, hi))
                written += 1
            bar.advance(1, names[i])
    split_dir = out / "data_split"
    split_dir.mkdir(exist_ok=True)
    train, val = _split(names, seed, val_fraction)
    _write_text(split_dir / f"{subset}.train.txt", "".join(f"{n}\n" for n in train))
    _write_text(split_dir / f"{subset}.val.txt", "".join(f"{n}\n" for n in val))
    return GenerateSummary(objects, written, skipped, len(train), len(val))


#: the unbroken, normalised mesh saved in each object folder of a --mesh dataset
ORIGINAL_FILE = "original.obj"
#: beside it: the file it came from and the repairs it took
SOURCE_FILE = "original.json"


def generate_from_meshes(
    out: Path,
    meshes: Sequence[str | os.PathLike[str]],
    pieces: tuple[int, int],
    fractures: int,
    seed: int,
    subset: str = "everyday",
    fracturer: Mapping[str, Any] | None = None,
    val_fraction: float = 0.2,
    progress: bool = True,
    *,
    registry: Registry,
    progress_seconds: float = PROGRESS_SECONDS,
) -> GenerateSummary:
    """Fracture user meshes into ``out/<subset>/<Category>/<stem>/fractured_<k>/`` beside the
    normalised ``original.obj`` and ``original.json`` (source file, repairs)
    (:mod:`sare.data.mesh_source`: category = the file's folder name).

    A file that is not a mesh, cannot be repaired or cannot be fractured is left out with a
    one-line reason in ``summary.refused``. Fracture seeds depend on the object's name, not on
    the other files; the object-level split takes ``val_fraction`` of the objects (1: all val,
    a held-out set).
    """
    from sare.data.mesh_source import find_meshes

    lo, hi = _check_settings(pieces, fractures, val_fraction, subset, all_val=True)
    sources, refused = find_meshes(meshes)
    node, breaker = _fracturer(fracturer, registry, hi)
    out = Path(out)
    meta = {
        "generator": "sare.data.generate",
        "meshes": [str(m) for m in meshes],  # as given: a rerun from the same place resumes
        "pieces": [lo, hi],
        "fractures": fractures,
        "seed": seed,
        "subset": subset,
        "fracturer": node,
        "val_fraction": val_fraction,
    }
    _check_meta(out, meta)
    with _undone_on_failure(out):
        return _generate_meshes(out, meta, sources, refused, meshes, fractures, seed, subset, val_fraction, progress, progress_seconds, breaker, lo, hi)


def _generate_meshes(out: Path, meta: dict[str, Any], sources: list[Any], refused: list[str], meshes: Sequence[str | os.PathLike[str]], fractures: int,
                     seed: int, subset: str, val_fraction: float, progress: bool, progress_seconds: float, breaker: Any, lo: int, hi: int) -> GenerateSummary:
    from sare.data.mesh_source import MeshRefused, prepare_mesh

    out.mkdir(parents=True, exist_ok=True)
    _remove_temporaries(out)
    _write_text(out / "meta.json", json.dumps(meta, indent=2) + "\n")
    written = skipped = 0
    names: list[str] = []
    repaired: list[str] = []
    with report_progress("fracturing", len(sources) * fractures, progress, progress_seconds) as bar:
        for src in sources:
            name = f"{subset}/{src.category}/{src.name}"
            folder = out / name
            index = int(hashlib.sha1(name.encode()).hexdigest()[:8], 16)
            todo = [k for k in range(fractures) if not (folder / f"fractured_{k}").is_dir()]
            try:
                if todo or not (folder / ORIGINAL_FILE).is_file():
                    prepared = prepare_mesh(src.path)
                    mesh = prepared.mesh
                    _write_mesh(folder / ORIGINAL_FILE, mesh)
                    _write_text(folder / SOURCE_FILE, json.dumps({"source": str(src.path), "repairs": list(prepared.repairs)}) + "\n")
                repairs = json.loads((folder / SOURCE_FILE).read_text()).get("repairs", []) if (folder / SOURCE_FILE).is_file() else []
                if repairs:
                    repaired.append(f"{src.path}: {', '.join(repairs)}")
                for k in todo:
                    _write_fracture(folder / f"fractured_{k}", _fracture(breaker, mesh, name, seed, index, k, lo, hi))
                    bar.advance(1, name)
            except MeshRefused as exc:
                refused.append(str(exc))
                continue
            except SareError as exc:
                refused.append(f"{src.path}: {exc}")
                shutil.rmtree(folder, ignore_errors=True)
                continue
            written += len(todo)
            skipped += fractures - len(todo)
            names.append(name)
            bar.advance(fractures - len(todo), name)
    if not names:
        raise SareError(f"no usable mesh in {', '.join(map(str, meshes))} ({len(refused)} refused; first: {refused[0] if refused else 'no files'})")
    if val_fraction == 1:
        train, val = [], sorted(names)
    else:
        train, val = _split(names, seed, val_fraction)
    split_dir = out / "data_split"
    split_dir.mkdir(exist_ok=True)
    _write_text(split_dir / f"{subset}.train.txt", "".join(f"{n}\n" for n in train))
    _write_text(split_dir / f"{subset}.val.txt", "".join(f"{n}\n" for n in val))
    return GenerateSummary(len(names), written, skipped, len(train), len(val), tuple(refused), tuple(repaired))


@contextmanager
def _undone_on_failure(out: Path) -> Iterator[None]:
    """A run that fails (or is interrupted) before any fracture of ``out`` exists leaves ``out`` as it
    found it: a new root is removed, an existing one gets its ``meta.json`` back (so a failed
    first run does not leave a folder that looks like data). Written fractures are kept: a rerun
    resumes from them, and ``meta.json`` describes them."""
    created = not out.exists()
    meta = out / "meta.json"
    before = meta.read_bytes() if meta.is_file() else None
    try:
        yield
    except BaseException:
        if not any(out.glob("*/*/*/fractured_*")):
            if created:
                shutil.rmtree(out, ignore_errors=True)
            elif before is None:
                meta.unlink(missing_ok=True)
            else:
                meta.write_bytes(before)
        raise


def _write_mesh(path: Path, mesh: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp{os.getpid()}{path.suffix}")
    save_mesh(mesh, tmp)
    os.replace(tmp, path)


def _fracture(breaker: Any, mesh: Any, name: str, seed: int, i: int, k: int, lo: int, hi: int) -> list[Any]:
    last: Exception | None = None
    for redraw in range(K_REDRAWS):
        num_seed, frac_seed = _fracture_seed(seed, i, k, redraw)
        num = lo + num_seed % (hi - lo + 1)
        try:
            return breaker.fracture(mesh, num, seed=frac_seed)
        except SareError as exc:  # the fracturer could not meet its constraints for this K
            last = exc
    raise SareError(f"cannot fracture {name} (fracture {k}) after {K_REDRAWS} draws of K: {last}")
