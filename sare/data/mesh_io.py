"""Read and write fragment files (OBJ / PLY / STL meshes and point clouds) with one-line errors.

OBJ files are written with 17 significant digits, so a save/load round trip is bit-exact.
"""

from __future__ import annotations

import io
import os
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from sare.errors import SareError
from sare.fragments import Fragment

SUFFIXES: tuple[str, ...] = (".obj", ".ply", ".stl")
#: extents (and areas, relative to extent**2) at or below this fraction of the coordinates count as zero
RELATIVE_EPS = 1e-12


class MeshFileError(SareError):
    """A fragment file is missing, unreadable, empty or degenerate."""


def _ply_normals(cloud: trimesh.PointCloud) -> np.ndarray | None:
    """Per-vertex ``nx, ny, nz`` of a PLY point cloud, from either layout trimesh reads: binary
    (a structured array) or ASCII (a dict of ``(n, 1)`` columns)."""
    raw = cloud.metadata.get("_ply_raw", {}).get("vertex", {}).get("data")
    if raw is None:
        return None
    names = (raw.dtype.names or ()) if hasattr(raw, "dtype") else tuple(raw)
    if not all(k in names for k in ("nx", "ny", "nz")):
        return None
    return np.column_stack([np.asarray(raw[k], dtype=np.float64).reshape(-1) for k in ("nx", "ny", "nz")])


def _distinct_points(points: np.ndarray, normals: np.ndarray | None) -> tuple[np.ndarray, np.ndarray | None]:
    """A point cloud without repeated points, in file order. Clouds resampled with replacement
    repeat points (RPF's ModelNet fractures: 2500 points, about 600-1200 distinct); a repeat adds
    nothing but zero neighbour distances, which degenerate normal estimates and local descriptors."""
    if len(points) == 0:
        return points, normals
    keep = np.sort(np.unique(points, axis=0, return_index=True)[1])
    return points[keep], None if normals is None else normals[keep]


def _load(path: Path) -> Any:
    """``trimesh.load``, with OBJ text decoded here: trimesh guesses a non-UTF-8 file's encoding
    with ``charset_normalizer`` when that happens to be installed and fails when it is not. Only
    comments and names can hold non-ASCII bytes, so undecodable bytes are replaced."""
    if path.suffix.lower() == ".obj":
        text = path.read_bytes().decode("utf-8", errors="replace")
        return trimesh.load(io.StringIO(text), file_type="obj", process=False)
    return trimesh.load(path, process=False)


def load_fragment(path: str | os.PathLike[str], name: str | None = None) -> Fragment:
    """Load one fragment (mesh, or point cloud with optional PLY normals) named after its stem."""
    path = Path(path)
    if not path.is_file():
        raise MeshFileError(f"cannot read fragment {path}: no such file")
    if path.suffix.lower() not in SUFFIXES:
        raise MeshFileError(f"cannot read fragment {path}: unsupported format (use {', '.join(SUFFIXES)})")
    try:
        loaded = _load(path)
    except ImportError:  # an optional decoder trimesh reaches for on garbage bytes
        raise MeshFileError(f"cannot read fragment {path}: not a valid {path.suffix.lower()} file") from None
    except Exception as exc:  # trimesh raises many types on corrupt files
        first = (str(exc).splitlines() or [type(exc).__name__])[0]
        raise MeshFileError(f"cannot read fragment {path}: {first}") from None
    if isinstance(loaded, trimesh.Scene):
        geoms = [g for g in loaded.geometry.values() if isinstance(g, trimesh.Trimesh)]
        loaded = trimesh.util.concatenate(geoms) if geoms else trimesh.PointCloud(np.zeros((0, 3)))
    normals = None
    if isinstance(loaded, trimesh.Trimesh) and len(loaded.faces) > 0:
        vertices, faces = np.asarray(loaded.vertices, dtype=np.float64), np.asarray(loaded.faces, dtype=np.int64)
    elif isinstance(loaded, (trimesh.Trimesh, trimesh.PointCloud)):
        vertices, faces = np.asarray(loaded.vertices, dtype=np.float64), None
        normals = _ply_normals(loaded) if isinstance(loaded, trimesh.PointCloud) else None
        vertices, normals = _distinct_points(vertices, normals)
    else:
        raise MeshFileError(f"cannot read fragment {path}: not a mesh or point cloud ({type(loaded).__name__})")
    if len(vertices) == 0:
        raise MeshFileError(f"fragment {path} has no vertices (empty, or not a valid {path.suffix.lower()} file)")
    if not np.all(np.isfinite(vertices)):
        raise MeshFileError(f"fragment {path} has NaN or infinite coordinates")
    # degeneracy relative to the coordinates' magnitude: any unit (1e-10 or 1e6) is fine
    extent = float(np.ptp(vertices, axis=0).max())
    if extent <= RELATIVE_EPS * float(np.abs(vertices).max()):
        raise MeshFileError(f"fragment {path} is degenerate (all points coincide)")
    if faces is not None and float(trimesh.triangles.area(vertices[faces]).sum()) <= RELATIVE_EPS * extent**2:
        raise MeshFileError(f"fragment {path} is degenerate (zero surface area)")
    return Fragment(name=name or path.stem, vertices=vertices, faces=faces, normals=normals)


def _write_obj(vertices: np.ndarray, faces: np.ndarray | None, path: Path) -> None:
    with open(path, "w") as fh:
        np.savetxt(fh, vertices, fmt="v %.17g %.17g %.17g")
        if faces is not None and len(faces):
            np.savetxt(fh, np.asarray(faces) + 1, fmt="f %d %d %d")


def _write_ply(vertices: np.ndarray, faces: np.ndarray | None, normals: np.ndarray | None, path: Path) -> None:
    """Binary PLY with float64 vertices (exact), optional normals and triangle faces."""
    names = ["x", "y", "z"] + (["nx", "ny", "nz"] if normals is not None else [])
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {len(vertices)}"]
    header += [f"property double {n}" for n in names]
    if faces is not None and len(faces):
        header += [f"element face {len(faces)}", "property list uchar int vertex_indices"]
    data = vertices if normals is None else np.hstack([vertices, normals])
    with open(path, "wb") as fh:
        fh.write(("\n".join([*header, "end_header"]) + "\n").encode())
        fh.write(np.ascontiguousarray(data, dtype="<f8").tobytes())
        if faces is not None and len(faces):
            rows = np.zeros(len(faces), dtype=[("n", "u1"), ("v", "<i4", (3,))])
            rows["n"], rows["v"] = 3, faces
            fh.write(rows.tobytes())


def save_mesh(obj: trimesh.Trimesh | Fragment, path: str | os.PathLike[str]) -> Path:
    """Write a mesh or fragment as OBJ or PLY (both exact, float64) or STL (float32), by suffix."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in SUFFIXES:
        raise MeshFileError(f"cannot write {path}: unsupported format (use {', '.join(SUFFIXES)})")
    if isinstance(obj, Fragment):
        vertices, faces, normals = obj.vertices, obj.faces, obj.normals
    else:
        vertices, faces, normals = np.asarray(obj.vertices), np.asarray(obj.faces), None
    path.parent.mkdir(parents=True, exist_ok=True)
    vertices = np.asarray(vertices, dtype=np.float64)
    if suffix == ".obj":
        _write_obj(vertices, faces, path)
    elif suffix == ".ply":
        _write_ply(vertices, faces, normals, path)
    elif faces is None or len(faces) == 0:
        raise MeshFileError(f"cannot write point cloud {path} as STL; use .ply or .obj")
    else:
        trimesh.Trimesh(vertices, faces, process=False).export(path)
    return path
