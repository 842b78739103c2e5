"""Scramble a fracture: every piece under a random rigid pose, with the ground truth to undo it.

Piece ``i`` (natural order) becomes ``out/piece_<i>.obj`` (``.ply`` for a point cloud with normals,
which OBJ cannot hold) = ``R_i (p - b_i) + u_i``: a random
rotation about its bounding-box centre ``b_i``, then a random offset ``u_i`` (each coordinate
uniform within one fracture extent), so the file's origin says nothing about where the fracture
surface lies (a vertex mean would: fracture faces hold most vertices). Vertex and face order are
shuffled too (each face's corners rotated cyclically, keeping its winding), so mating pieces'
shared vertices do not come in corresponding order. ``gt_poses.json`` stores
``T_i = [R_i^T | b_i - R_i^T u_i]``, which maps the scrambled piece back into the assembled frame
(``p = R_i^T p' + t_i``); ``gt_out`` writes it elsewhere instead (a benchmark instance whose
folder holds only the pieces). With ``rotate=False`` every ``R_i`` is the identity: pieces keep
their orientation and are only moved.

The instance is written to a temporary sibling folder and renamed into place, under the folder's
lock (:func:`sare.outdir.staged_dir`), so a failure leaves nothing behind. A non-empty ``out`` is
refused unless ``force`` (then its contents are replaced: stale pieces of an earlier instance
would join the next assembly); ``out`` never overlaps the source and is never a symbolic link.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from sare.data.formats import DatasetLayoutError, piece_files
from sare.data.mesh_io import load_fragment, save_mesh
from sare.data.poses import write_poses
from sare.errors import SareError
from sare.fragments import Fragment
from sare.outdir import staged_dir
from sare.paths import check_out_dir, check_out_file

GT_FILE = "gt_poses.json"


def scramble_fracture(fracture_dir: str | os.PathLike[str], out: str | os.PathLike[str], seed: int, rotate: bool = True,
                      force: bool = False, gt_out: str | os.PathLike[str] | None = None) -> dict[str, np.ndarray]:
    """Write the scrambled pieces and ``gt_poses.json`` (or ``gt_out``); return ``{file name: 4x4 transform}``."""
    src = Path(fracture_dir)
    files = piece_files(src) if src.is_dir() else []
    if not files:
        raise DatasetLayoutError(f"no piece files (.obj/.ply) in {src}; pass a fracture folder such as .../fractured_0")
    if len(files) < 2:
        raise SareError(f"{src} holds one piece ({files[0].name}); a fracture to scramble needs at least 2")
    if seed < 0:
        raise SareError(f"--seed must be >= 0, got {seed}")
    out = _check_out(src, Path(out), force)
    gt_path = None if gt_out is None else _check_gt_out(Path(gt_out), out)
    with staged_dir(out, "--out", force, lock="scrambled instance") as tmp:
        poses = _write_instance(files, tmp, seed, rotate)
        if gt_path is None:
            write_poses(tmp / GT_FILE, poses, **_gt_meta(src))
    if gt_path is not None:  # after the instance is in place: a failure before leaves neither
        write_poses(gt_path, poses, **_gt_meta(src))
    return poses


def _gt_meta(src: Path) -> dict[str, str]:
    return {"source": str(src), "convention": "p_assembled = R p + t"}


def _check_gt_out(path: Path, out: Path) -> Path:
    check_out_file(path, "--gt-out")
    target, folder = path.absolute(), out.absolute()
    if folder == target or folder in target.parents:
        raise SareError(f"--gt-out {path} lies in --out {out}; write the ground truth outside the instance")
    return path


def _check_out(src: Path, out: Path, force: bool) -> Path:
    check_out_dir(out, "--out")
    source, target = src.resolve(), out.resolve()
    if target == source or source in target.parents or target in source.parents:
        raise SareError(f"--out {out} overlaps the source fracture {src}; write the scrambled instance to a folder outside it")
    if target == Path.cwd() or target in Path.cwd().parents:
        raise SareError(f"--out {out} is the working directory or holds it; write the scrambled instance to a folder of its own")
    return out


def _write_instance(files: list[Path], out: Path, seed: int, rotate: bool) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    frags = [load_fragment(path) for path in files]
    every = np.concatenate([f.vertices for f in frags])
    extent = float((every.max(axis=0) - every.min(axis=0)).max())
    poses: dict[str, np.ndarray] = {}
    for i, frag in enumerate(frags):
        rot = Rotation.random(random_state=rng).as_matrix() if rotate else np.eye(3)
        centre = (frag.vertices.max(axis=0) + frag.vertices.min(axis=0)) / 2
        offset = rng.uniform(-extent, extent, size=3)
        vertices, faces, normals = shuffled(frag.vertices, frag.faces, frag.normals, rng)
        moved = (vertices - centre) @ rot.T + offset
        name = f"piece_{i}.obj" if frag.is_mesh or frag.normals is None else f"piece_{i}.ply"  # OBJ would drop a point cloud's normals
        save_mesh(Fragment(name=name, vertices=moved, faces=faces, normals=None if normals is None else normals @ rot.T), out / name)
        transform = np.eye(4)
        transform[:3, :3], transform[:3, 3] = rot.T, centre - rot.T @ offset
        poses[name] = transform
    return poses


def shuffled(vertices: np.ndarray, faces: np.ndarray | None, normals: np.ndarray | None,
             rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """The same surface with vertices and faces in random order, each face's corners rotated
    cyclically (its winding, hence its normal, kept)."""
    order = rng.permutation(len(vertices))
    new_index = np.empty_like(order)
    new_index[order] = np.arange(len(order))
    if faces is not None and len(faces):
        faces = new_index[np.asarray(faces)][rng.permutation(len(faces))]
        shift = rng.integers(0, faces.shape[1], size=len(faces))
        faces = faces[np.arange(len(faces))[:, None], (np.arange(faces.shape[1])[None, :] + shift[:, None]) % faces.shape[1]]
    return vertices[order], faces, None if normals is None else normals[order]
