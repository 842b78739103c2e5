"""Read and write fragment files (OBJ / PLY / STL meshes and point clouds) with one-line errors.

OBJ files are written with 17 significant digits, so a save/load round trip is bit-exact.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import trimesh

from sare.data.fragments import Fragment
from sare.errors import SareError

SUFFIXES: tuple[str, ...] = (".obj", ".ply", ".stl")


class MeshFileError(SareError):
    """A fragment file is missing, unreadable, empty or degenerate."""


def _ply_normals(cloud: trimesh.PointCloud) -> np.ndarray | None:
    raw = cloud.metadata.get("_ply_raw", {}).get("vertex", {}).get("data")
    if raw is None or not all(k in raw.dtype.names for k in ("nx", "ny", "nz")):
        return None
    return np.column_stack([raw["nx"], raw["ny"], raw["nz"]]).astype(np.float64)


def load_fragment(path: str | os.PathLike[str], name: str | None = None) -> Fragment:
    """Load one fragment (mesh, or point cloud with optional PLY normals) named after its stem."""
    path = Path(path)
    if not path.is_file():
        raise MeshFileError(f"cannot read fragment {path}: no such file")
    if path.suffix.lower() not in SUFFIXES:
        raise MeshFileError(f"cannot read fragment {path}: unsupported format (use {', '.join(SUFFIXES)})")
    try:
        loaded = trimesh.load(path, process=False)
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
    else:
        raise MeshFileError(f"cannot read fragment {path}: not a mesh or point cloud ({type(loaded).__name__})")
    if len(vertices) == 0:
        raise MeshFileError(f"fragment {path} is empty (no vertices)")
    if not np.all(np.isfinite(vertices)):
        raise MeshFileError(f"fragment {path} has NaN or infinite coordinates")
    if float(np.ptp(vertices, axis=0).max()) < 1e-9:
        raise MeshFileError(f"fragment {path} is degenerate (all points coincide)")
    if faces is not None and float(trimesh.triangles.area(vertices[faces]).sum()) < 1e-18:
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
