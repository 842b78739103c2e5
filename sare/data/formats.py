"""On-disk dataset layouts: Breaking Bad folders (walk) and the RPF / GARF HDF5 files (write).

Breaking Bad: ``<root>/data_split/<subset>.<split>.txt`` lists objects (``everyday/Vase/vase_003``);
each object folder holds fracture folders (``fractured_*``, ``mode_*``) of ``piece_*.obj|ply``.

RPF HDF5: ``data_split/<ds>/{train,val}`` (bytes keys ``<ds>/<object>/<fracture>``) and
``<key>/<part>/{vertices, faces}``. GARF HDF5: ``data_split/<category>/{train,val}`` and
``<key>/pieces_names``, ``<key>/pieces/<k>/{vertices, faces, shared_faces}`` where
``shared_faces[f]`` is the piece a face is shared with (all 3 vertices coincide at 5 decimals)
or -1 on the outer surface. Vertices are stored as float64 so conversions are exact.
"""

from __future__ import annotations

import fnmatch
import os
import re
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np

from sare.errors import SareError

PIECE_SUFFIXES = (".obj", ".ply")
SPLITS = ("train", "val")


class DatasetLayoutError(SareError):
    """A dataset folder or file is not laid out as its format requires."""


def natural_key(name: str) -> list[object]:
    """Sort key putting ``piece_2`` before ``piece_10``."""
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", name)]


def split_path(root: str | os.PathLike[str], subset: str, split: str) -> Path:
    return Path(root) / "data_split" / f"{subset}.{split}.txt"


def read_split(root: str | os.PathLike[str], subset: str, split: str) -> list[str]:
    """Object paths of a Breaking Bad split file (blank lines dropped)."""
    path = split_path(root, subset, split)
    if not path.is_file():
        raise DatasetLayoutError(f"split file not found: expected {path} (Breaking Bad layout <root>/data_split/<subset>.<split>.txt)")
    return [line.strip().strip("/") for line in path.read_text().splitlines() if line.strip()]


def piece_files(folder: Path) -> list[Path]:
    """The piece meshes of one fracture folder, in natural order."""
    files = [p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in PIECE_SUFFIXES]
    return sorted(files, key=lambda p: natural_key(p.name))


def fracture_folders(root: Path, obj: str, patterns: Iterable[str]) -> list[str]:
    """Fracture folders (relative to root) of an object; an entry that is itself a fracture folder
    (it holds pieces, as in RPF's demo splits) is returned as is."""
    folder = root / obj
    if not folder.is_dir():
        return []
    subdirs = sorted((p for p in folder.iterdir() if p.is_dir()), key=lambda p: natural_key(p.name))
    matched = [f"{obj}/{p.name}" for p in subdirs if any(fnmatch.fnmatch(p.name, pat) for pat in patterns)]
    if not matched and piece_files(folder):
        return [obj]
    return matched


def _bb_fractures(root: Path, subset: str, patterns: Iterable[str]) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for split in SPLITS:
        out[split] = [f for obj in read_split(root, subset, split) for f in fracture_folders(root, obj, patterns)]
    return out


def _load_pieces(folder: Path) -> list[tuple[str, np.ndarray, np.ndarray | None]]:
    from sare.data.mesh_io import load_fragment

    return [(f.name, f.vertices, f.faces) for f in (load_fragment(p) for p in piece_files(folder))]


def shared_faces(pieces: list[tuple[np.ndarray, np.ndarray]], decimals: int = 5) -> list[np.ndarray]:
    """GARF's fracture-face rule: face of piece i is shared with j when all three of its vertices,
    rounded to ``decimals``, are vertices of piece j; -1 otherwise (lowest j wins)."""
    rounded = [np.round(v, decimals) for v, _ in pieces]
    keys = [{tuple(row) for row in r.tolist()} for r in rounded]
    out = []
    for i, (_, faces) in enumerate(pieces):
        label = np.full(len(faces), -1, dtype=np.int64)
        corner = [tuple(row) for row in rounded[i].tolist()]
        for j in range(len(pieces)):
            if j == i:
                continue
            in_j = np.fromiter((c in keys[j] for c in corner), dtype=bool, count=len(corner))
            hit = in_j[faces].all(axis=1) & (label == -1)
            label[hit] = j
        out.append(label)
    return out


def _write_hdf5(bb_root: str | os.PathLike[str], out_file: str | os.PathLike[str], subset: str,
                patterns: tuple[str, ...], write_fracture: Callable[[Any, str, list], None]) -> int:
    """Split lists plus one ``write_fracture(h5, key, pieces)`` call per fracture; returns the count."""
    import h5py

    root = Path(bb_root)
    splits = _bb_fractures(root, subset, patterns)
    count = 0
    out_file = Path(out_file)
    tmp = out_file.with_name(f".{out_file.name}.tmp{os.getpid()}")  # a failure leaves no partial file
    try:
        with h5py.File(tmp, "w") as h5:
            for split, keys in splits.items():
                h5.create_dataset(f"data_split/{subset}/{split}", data=np.array([k.encode() for k in keys], dtype="S"))
            for key in dict.fromkeys(splits["train"] + splits["val"]):
                write_fracture(h5, key, _load_pieces(root / key))
                count += 1
        os.replace(tmp, out_file)
    finally:
        tmp.unlink(missing_ok=True)
    return count


def write_rpf_hdf5(
    bb_root: str | os.PathLike[str],
    out_file: str | os.PathLike[str],
    subset: str = "everyday",
    patterns: tuple[str, ...] = ("fractured_*", "mode_*"),
) -> int:
    """Convert a Breaking Bad folder into the RPF HDF5 layout; returns the number of fractures."""

    def write(h5: Any, key: str, pieces: list) -> None:
        for name, vertices, faces in pieces:
            part = h5.create_group(f"{key}/{name}")
            part.create_dataset("vertices", data=vertices, compression="gzip")
            if faces is not None:
                part.create_dataset("faces", data=faces, compression="gzip")

    return _write_hdf5(bb_root, out_file, subset, patterns, write)


def write_garf_hdf5(
    bb_root: str | os.PathLike[str],
    out_file: str | os.PathLike[str],
    subset: str = "everyday",
    patterns: tuple[str, ...] = ("fractured_*", "mode_*"),
) -> int:
    """Convert a Breaking Bad folder into GARF's HDF5 layout (with ``shared_faces``)."""

    def write(h5: Any, key: str, pieces: list) -> None:
        if any(faces is None for _, _, faces in pieces):
            raise DatasetLayoutError(f"{Path(bb_root) / key}: GARF layout needs meshes, found a point cloud")
        labels = shared_faces([(v, f) for _, v, f in pieces])
        group = h5.create_group(key)
        group.create_dataset("pieces_names", data=np.array([n.encode() for n, _, _ in pieces], dtype="S"))
        for k, ((_, vertices, faces), label) in enumerate(zip(pieces, labels)):
            g = group.create_group(f"pieces/{k}")
            g.create_dataset("vertices", data=vertices, compression="gzip")
            g.create_dataset("faces", data=faces, compression="gzip")
            g.create_dataset("shared_faces", data=label, compression="gzip")

    return _write_hdf5(bb_root, out_file, subset, patterns, write)
