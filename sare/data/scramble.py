"""Scramble a fracture: every piece under a random rigid pose, with the ground truth to undo it.

Piece ``i`` (natural order) becomes ``out/piece_<i>.obj`` (``.ply`` for a point cloud with normals,
which OBJ cannot hold) = ``R_i (p - c_i)`` (random rotation,
centroid ``c_i`` moved to the origin); ``out/gt_poses.json`` stores ``T_i = [R_i^T | c_i]``, which
maps the scrambled piece back into the assembled frame (``p = R_i^T p' + c_i``). With
``rotate=False`` every ``R_i`` is the identity: pieces keep their orientation and are only moved.

The instance is written to a temporary sibling folder and renamed into place, so a failure leaves
nothing behind. A non-empty ``out`` is refused unless ``force`` (then its contents are replaced:
stale pieces of an earlier instance would join the next assembly); ``out`` never overlaps the source.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from sare.data.formats import DatasetLayoutError, piece_files
from sare.data.fragments import Fragment
from sare.data.mesh_io import load_fragment, save_mesh
from sare.data.poses import write_poses
from sare.errors import SareError
from sare.paths import check_out_dir

GT_FILE = "gt_poses.json"


def scramble_fracture(fracture_dir: str | os.PathLike[str], out: str | os.PathLike[str], seed: int, rotate: bool = True,
                      force: bool = False) -> dict[str, np.ndarray]:
    """Write the scrambled pieces and ``gt_poses.json``; return ``{file name: 4x4 transform}``."""
    src = Path(fracture_dir)
    files = piece_files(src) if src.is_dir() else []
    if not files:
        raise DatasetLayoutError(f"no piece files (.obj/.ply) in {src}; pass a fracture folder such as .../fractured_0")
    if seed < 0:
        raise SareError(f"--seed must be >= 0, got {seed}")
    out = _check_out(src, Path(out), force).resolve()
    tmp = out.with_name(f".{out.name}.tmp{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        poses = _write_instance(files, src, tmp, seed, rotate)
        if out.exists():
            shutil.rmtree(out)
        os.replace(tmp, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return poses


def _check_out(src: Path, out: Path, force: bool) -> Path:
    check_out_dir(out, "--out")
    source, target = src.resolve(), out.resolve()
    if target == source or source in target.parents or target in source.parents:
        raise SareError(f"--out {out} overlaps the source fracture {src}; write the scrambled instance to a folder outside it")
    if target == Path.cwd() or target in Path.cwd().parents:
        raise SareError(f"--out {out} is the working directory or holds it; write the scrambled instance to a folder of its own")
    if out.is_dir() and any(out.iterdir()) and not force:
        raise SareError(f"--out {out} is not empty (files of an earlier instance would mix in); choose an empty folder, or pass --force to replace it")
    return out


def _write_instance(files: list[Path], src: Path, out: Path, seed: int, rotate: bool) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    poses: dict[str, np.ndarray] = {}
    for i, path in enumerate(files):
        frag = load_fragment(path)
        rot = Rotation.random(random_state=rng).as_matrix() if rotate else np.eye(3)
        centre = frag.vertices.mean(axis=0)
        moved = (frag.vertices - centre) @ rot.T
        normals = None if frag.normals is None else frag.normals @ rot.T
        name = f"piece_{i}.obj" if frag.normals is None else f"piece_{i}.ply"  # OBJ would drop a point cloud's normals
        save_mesh(Fragment(name=name, vertices=moved, faces=frag.faces, normals=normals), out / name)
        transform = np.eye(4)
        transform[:3, :3], transform[:3, 3] = rot.T, centre
        poses[name] = transform
    write_poses(out / GT_FILE, poses, source=str(src), convention="p_assembled = R p + t")
    return poses
