"""User meshes as fracture inputs: find them, load them, make them watertight, normalise them.

:func:`find_meshes` turns files and folders into :class:`SourceMesh` entries (category = the
name of the folder a file lies in) plus a one-line reason for every file it cannot use;
:func:`prepare_mesh` returns a watertight, unit-box-normalised solid or raises
:class:`MeshRefused` with a one-line reason.

Repair, in order: merge vertices that coincide (texture seams split them), drop degenerate and
duplicate faces, split pinched (bow-tie) vertices, drop loose parts under 1 % of the area (scan
floaters), close each hole with a cap (the loop flattened onto its best-fit plane and
triangulated by manifold3d), orient outwards. A hole is capped only if its flattened loop does
not cross itself, and all caps stay under ``MAX_CAP_AREA`` of the surface, so an open scan (a range map, a terrain) is refused rather than
turned into a made-up solid. manifold3d has the last word: the result must be a 2-manifold it
accepts, the same check the fracturer's booleans need. (trimesh's ``fill_holes`` closes only
triangular and quad holes; no repair library beyond trimesh and manifold3d is needed.)
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import manifold3d
import numpy as np
import trimesh
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from sare.data.shapes import normalise, trimesh_to_manifold
from sare.errors import SareError

#: file types read as source meshes
MESH_SUFFIXES: tuple[str, ...] = (".obj", ".ply", ".stl", ".glb")
#: hole caps may add at most this fraction of the surface area
MAX_CAP_AREA = 0.10
#: loose parts with less than this fraction of the surface area are dropped
MIN_PART_AREA = 0.01


class MeshRefused(SareError):
    """A source mesh cannot be made into a watertight solid."""


@dataclass(frozen=True)
class SourceMesh:
    """One input mesh file and the dataset names it gets."""

    path: Path
    category: str
    name: str


@dataclass(frozen=True)
class PreparedMesh:
    """A watertight, unit-box-normalised solid and what repair did to it (empty: nothing)."""

    mesh: trimesh.Trimesh
    repairs: tuple[str, ...]


def _clean_name(text: str, fallback: str) -> str:
    name = re.sub(r"[^A-Za-z0-9_-]+", "_", text).strip("_")
    return name or fallback


def find_meshes(paths: Iterable[str | os.PathLike[str]]) -> tuple[list[SourceMesh], list[str]]:
    """Mesh files under ``paths`` (files, or folders searched recursively), sorted by path, and a
    one-line reason for each file that is not one. Object names are file stems, made unique
    within a category by a ``_2``, ``_3``... suffix."""
    files: list[Path] = []
    refused: list[str] = []
    for raw in paths:
        path = Path(raw)
        if path.is_dir():
            files += sorted(p for p in path.rglob("*") if p.is_file() and not p.name.startswith("."))
        elif path.is_file():
            files.append(path)
        else:
            raise SareError(f"--mesh {path}: no such file or folder")
    found: list[SourceMesh] = []
    taken: set[tuple[str, str]] = set()
    for path in dict.fromkeys(files):
        if path.suffix.lower() not in MESH_SUFFIXES:
            refused.append(f"{path}: not a mesh file (use {', '.join(MESH_SUFFIXES)})")
            continue
        category = _clean_name(path.resolve().parent.name, "Object")
        stem = _clean_name(path.stem, "mesh")
        name, n = stem, 1
        while (category, name) in taken:
            n += 1
            name = f"{stem}_{n}"
        taken.add((category, name))
        found.append(SourceMesh(path, category, name))
    return found, refused


def load_mesh(path: Path) -> trimesh.Trimesh:
    """The triangles of a mesh file (a GLB scene is flattened with its transforms)."""
    try:
        loaded = trimesh.load(path, force="mesh", process=False)
    except Exception as exc:  # trimesh raises many types on corrupt files
        first = (str(exc).splitlines() or [type(exc).__name__])[0]
        raise MeshRefused(f"{path}: cannot read it ({first})") from None
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise MeshRefused(f"{path}: no triangles (a point cloud or empty file); give a surface mesh")
    vertices = np.asarray(loaded.vertices, dtype=np.float64)
    if not np.all(np.isfinite(vertices)):
        raise MeshRefused(f"{path}: NaN or infinite vertex coordinates")
    return trimesh.Trimesh(vertices, np.asarray(loaded.faces, dtype=np.int64), process=False)


def _boundary_loops(mesh: trimesh.Trimesh) -> list[np.ndarray]:
    """Closed loops of directed boundary edges (each as the vertex sequence, in face order)."""
    directed = mesh.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    key = np.sort(directed, axis=1)
    _, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    boundary = directed[counts[inverse.ravel()] == 1]
    nxt: dict[int, int] = {}
    for a, b in boundary.tolist():
        if a in nxt:
            raise MeshRefused("a vertex is on two holes at once (a bow-tie boundary)")
        nxt[a] = b
    loops: list[np.ndarray] = []
    while nxt:
        start, loop = next(iter(nxt)), []
        v = start
        while True:
            loop.append(v)
            v = nxt.pop(v)
            if v == start:
                break
            if v not in nxt:
                raise MeshRefused("a hole boundary does not close")
        loops.append(np.asarray(loop))
    return loops


def _cap(vertices: np.ndarray, loop: np.ndarray) -> np.ndarray | None:
    """Triangles (vertex ids, facing like the surface around it) closing ``loop``: the loop seen
    along its best-fit normal, triangulated by manifold3d; None when that view folds over."""
    pts = vertices[loop]
    centred = pts - pts.mean(axis=0)
    basis = np.linalg.svd(centred, full_matrices=False)[2][:2]
    flat = centred @ basis.T
    x, y = flat[:, 0], flat[:, 1]
    signed = 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))
    if signed == 0:
        return None
    if signed < 0:  # manifold3d wants counter-clockwise polygons
        flat[:, 1] *= -1
    tris = np.asarray(manifold3d.triangulate([np.ascontiguousarray(flat)]), dtype=np.int64).reshape(-1, 3)
    p = flat[tris]
    area = 0.5 * ((p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1]) - (p[:, 1, 1] - p[:, 0, 1]) * (p[:, 2, 0] - p[:, 0, 0]))
    if len(tris) != len(loop) - 2 or area.min() < 0 or abs(area.sum() - abs(signed)) > 1e-9 * abs(signed):
        return None  # the loop crosses itself when flattened
    return loop[tris[:, ::-1]]  # the hole's edges run the other way round in the cap


def _fill_holes(mesh: trimesh.Trimesh) -> tuple[trimesh.Trimesh, int]:
    loops = _boundary_loops(mesh)
    if not loops:
        return mesh, 0
    caps = []
    for loop in loops:
        cap = _cap(mesh.vertices, loop)
        if cap is None:
            raise MeshRefused(f"a hole of {len(loop)} edges folds over when flattened, so it cannot be capped; close it in a mesh editor")
        caps.append(cap)
    faces = np.vstack(caps)
    added = float(trimesh.triangles.area(mesh.vertices[faces]).sum())
    if added > MAX_CAP_AREA * mesh.area:
        raise MeshRefused(
            f"an open surface, not a closed object: closing its {len(loops)} holes would add "
            f"{100 * added / mesh.area:.0f} % of its area (limit {100 * MAX_CAP_AREA:.0f} %)"
        )
    return trimesh.Trimesh(mesh.vertices, np.vstack([mesh.faces, faces]), process=False), len(loops)


def _split_pinched_vertices(mesh: trimesh.Trimesh) -> tuple[trimesh.Trimesh, int]:
    """One vertex per fan of faces around it: a vertex where two sheets touch only at a point
    (a bow tie) becomes one vertex per sheet, so each sheet's hole boundary is a simple loop."""
    faces = mesh.faces
    corner = np.arange(faces.size).reshape(faces.shape)  # corner id = 3 * face + slot
    halves = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    corners = corner[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    key = np.sort(halves, axis=1)
    order = np.lexsort((key[:, 1], key[:, 0]))
    twin = np.all(key[order][1:] == key[order][:-1], axis=1)  # an edge's two half-edges (no edge has three)
    i, j = order[:-1][twin], order[1:][twin]
    rows, cols = [], []
    for a in (0, 1):  # corners of the same vertex across a shared edge belong to one fan
        for b in (0, 1):
            same = halves[i, a] == halves[j, b]
            rows.append(corners[i, a][same])
            cols.append(corners[j, b][same])
    rows, cols = np.concatenate(rows), np.concatenate(cols)
    graph = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(faces.size, faces.size))
    count, fan = connected_components(graph, directed=False)
    split = count - len(np.unique(faces))
    if split == 0:
        return mesh, 0
    vertex_of_fan = np.zeros(count, dtype=np.int64)
    vertex_of_fan[fan] = faces.ravel()
    return trimesh.Trimesh(mesh.vertices[vertex_of_fan], fan.reshape(faces.shape), process=False), split


def repair(mesh: trimesh.Trimesh) -> tuple[trimesh.Trimesh, tuple[str, ...]]:
    """A watertight, outward-oriented copy of ``mesh`` and the repairs it took (see module doc)."""
    done: list[str] = []
    if mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0:
        return mesh.copy(), ()
    out = mesh.copy()
    before = len(out.vertices)
    out.merge_vertices(merge_tex=True, merge_norm=True)
    if len(out.vertices) < before:
        done.append(f"merged {before - len(out.vertices)} duplicate vertices")
    keep = out.nondegenerate_faces() & out.unique_faces()
    if not keep.all():
        done.append(f"dropped {int((~keep).sum())} degenerate or duplicate faces")
        out.update_faces(keep)
    out.remove_unreferenced_vertices()
    _, counts = np.unique(out.edges_sorted, axis=0, return_counts=True)
    if (counts > 2).any():
        raise MeshRefused(f"{int((counts > 2).sum())} non-manifold edges (shared by more than two faces); remesh it first")
    out, pinched = _split_pinched_vertices(out)
    if pinched:
        done.append(f"split {pinched} pinched vertices")
    parts = out.split(only_watertight=False)
    big = [p for p in parts if p.area >= MIN_PART_AREA * out.area]
    if len(big) < len(parts):
        done.append(f"dropped {len(parts) - len(big)} loose parts")
        out = trimesh.util.concatenate(big)
    out, holes = _fill_holes(out)
    if holes:
        done.append(f"closed {holes} holes")
    trimesh.repair.fix_winding(out)
    if out.volume < 0:
        out.invert()
        done.append("turned inside out")
    if not out.is_watertight or out.volume <= 0:
        raise MeshRefused("still not a closed, outward-facing surface after repair")
    return out, tuple(done)


def prepare_mesh(path: str | os.PathLike[str]) -> PreparedMesh:
    """Load ``path``, repair it if needed and normalise it to the unit box (max side 1, centred).

    Raises :class:`MeshRefused` with a one-line reason naming the file."""
    path = Path(path)
    mesh = load_mesh(path)
    if float(np.ptp(mesh.vertices, axis=0).max()) <= 0:
        raise MeshRefused(f"{path}: degenerate (all vertices coincide)")
    try:
        fixed, repairs = repair(mesh)
    except MeshRefused as exc:
        raise MeshRefused(f"{path}: {exc}") from None
    unit = normalise(fixed)
    try:
        trimesh_to_manifold(unit)
    except ValueError as exc:
        raise MeshRefused(f"{path}: not a 2-manifold after repair ({exc})") from None
    return PreparedMesh(unit, repairs)
