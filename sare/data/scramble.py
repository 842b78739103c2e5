"""Scramble a fracture: every piece under a random rigid pose, with the ground truth to undo it.

Piece ``i`` (natural order) becomes ``out/piece_<i>.obj`` = ``R_i (p - c_i)`` (random rotation,
centroid ``c_i`` moved to the origin); ``out/gt_poses.json`` stores ``T_i = [R_i^T | c_i]``, which
maps the scrambled piece back into the assembled frame (``p = R_i^T p' + c_i``). With
``rotate=False`` every ``R_i`` is the identity: pieces keep their orientation and are only moved.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from sare.data.formats import DatasetLayoutError, piece_files
from sare.data.fragments import Fragment
from sare.data.mesh_io import load_fragment, save_mesh
from sare.eval.poses import write_poses

GT_FILE = "gt_poses.json"


def scramble_fracture(fracture_dir: str | os.PathLike[str], out: str | os.PathLike[str], seed: int, rotate: bool = True) -> dict[str, np.ndarray]:
    """Write the scrambled pieces and ``gt_poses.json``; return ``{file name: 4x4 transform}``."""
    src = Path(fracture_dir)
    files = piece_files(src) if src.is_dir() else []
    if not files:
        raise DatasetLayoutError(f"no piece files (.obj/.ply) in {src}; pass a fracture folder such as .../fractured_0")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    poses: dict[str, np.ndarray] = {}
    for i, path in enumerate(files):
        frag = load_fragment(path)
        rot = Rotation.random(random_state=rng).as_matrix() if rotate else np.eye(3)
        centre = frag.vertices.mean(axis=0)
        moved = (frag.vertices - centre) @ rot.T
        normals = None if frag.normals is None else frag.normals @ rot.T
        name = f"piece_{i}.obj"
        save_mesh(Fragment(name=name, vertices=moved, faces=frag.faces, normals=normals), out / name)
        transform = np.eye(4)
        transform[:3, :3], transform[:3, 3] = rot.T, centre
        poses[name] = transform
    write_poses(out / GT_FILE, poses, source=str(src), convention="p_assembled = R p + t")
    return poses
