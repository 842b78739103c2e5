"""Posed fragments as files: a GLB scene with one named node per fragment, and one merged PLY."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from sare.atomic import atomic_write_bytes
from sare.fragments import Fragment
from sare.viz.colors import fragment_rgba


def _geometry(frag: Fragment, color: np.ndarray):
    import trimesh

    if frag.is_mesh:
        return trimesh.Trimesh(frag.vertices, frag.faces, vertex_colors=np.tile(color, (len(frag.vertices), 1)), process=False)
    return trimesh.PointCloud(frag.vertices, colors=np.tile(color, (len(frag.vertices), 1)))


def posed_scene(fragments: Sequence[Fragment], poses: Mapping[str, np.ndarray]):
    """A ``trimesh.Scene`` whose node ``fragment.name`` holds the fragment in its own frame under
    the transform ``poses[name]`` (own frame -> assembled frame), coloured per fragment."""
    import trimesh

    scene = trimesh.Scene()
    for i, frag in enumerate(fragments):
        scene.add_geometry(_geometry(frag, fragment_rgba(i)), node_name=frag.name, geom_name=frag.name,
                           transform=np.asarray(poses[frag.name], dtype=np.float64))
    return scene


def write_glb(path: Path, fragments: Sequence[Fragment], poses: Mapping[str, np.ndarray]) -> Path:
    """``path`` (.glb): :func:`posed_scene`, so viewers can pick and hide single fragments."""
    return atomic_write_bytes(path, posed_scene(fragments, poses).export(file_type="glb"))


def write_merged_ply(path: Path, fragments: Sequence[Fragment], poses: Mapping[str, np.ndarray]) -> Path:
    """One PLY of every fragment under its pose, coloured per fragment (a mesh when all are meshes)."""
    import trimesh

    verts, faces, colors, offset, meshes = [], [], [], 0, all(f.is_mesh for f in fragments)
    for i, frag in enumerate(fragments):
        T = np.asarray(poses[frag.name], dtype=np.float64)
        verts.append(frag.vertices @ T[:3, :3].T + T[:3, 3])
        colors.append(np.tile(fragment_rgba(i), (len(frag.vertices), 1)))
        if meshes:
            faces.append(frag.faces + offset)
        offset += len(frag.vertices)
    v, c = np.concatenate(verts), np.concatenate(colors)
    geom = trimesh.Trimesh(v, np.concatenate(faces), vertex_colors=c, process=False) if meshes else trimesh.PointCloud(v, colors=c)
    return atomic_write_bytes(path, geom.export(file_type="ply"))
