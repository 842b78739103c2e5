"""Robustness rows (issue 33 item 5): generated held-out fractures given as a scan would give them.

    python benchmarks/real_robustness.py --checkpoint runs/quickstart/default/model.safetensors \\
        --data data/quickstart --split data/quickstart/data_split/everyday.val.txt [--objects 4] \\
        [--points 40000] [--work runs/real_robustness] [--json FILE]

Each of the first ``--objects`` held-out fractures is scrambled once (``sare data scramble``,
seed 0), then given to ``sare assemble`` as:

- ``mesh``: the scrambled meshes (the reference);
- ``cloud + normals`` / ``cloud without normals``: ``--points`` area-uniform samples per piece, with
  the faces' normals or without (sare estimates them);
- ``noise 0.2 %``: Gaussian noise of 0.2 % of the object's extent on every vertex;
- ``eroded fracture``: the fracture faces' vertices (within 0.5 % of the extent of another piece in
  the assembled frame) moved 0.3 % of the extent inwards, so mating faces no longer coincide;
- ``jittered fracture``: the same vertices moved by Gaussian noise of 0.3 % of the extent.

Scored with the GARF protocol against the scramble's ground truth (the perturbations keep each
piece's frame). Per variant: PA with a bootstrap 95 % interval over objects, RMSE(R), seconds.
"""

from __future__ import annotations

import argparse
import json
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
from real_table import case_name, find_cases, scrambled, summarise
from scipy.spatial import cKDTree

from sare.assemble import assemble, piece_paths
from sare.atomic import atomic_write_text
from sare.cli.score_cmd import score_instance
from sare.data.mesh_io import load_fragment, save_mesh
from sare.data.poses import read_poses, write_poses
from sare.data.scramble import GT_FILE
from sare.fragments import Fragment
from sare.plugins import load_plugins

NOISE, FRACTURE_BAND, ERODE = 0.002, 0.005, 0.003


def _pieces(instance: Path) -> tuple[list[Fragment], dict[str, np.ndarray]]:
    return [load_fragment(p, name=p.name) for p in piece_paths([str(instance)])], read_poses(instance / GT_FILE)


def _extent(frags: list[Fragment], gt: dict[str, np.ndarray]) -> float:
    pts = np.concatenate([f.vertices @ gt[f.name][:3, :3].T + gt[f.name][:3, 3] for f in frags])
    return float(np.ptp(pts, axis=0).max())


def _fracture_vertices(frags: list[Fragment], gt: dict[str, np.ndarray], band: float) -> list[np.ndarray]:
    """Per piece, whether each vertex lies within ``band`` of another piece (assembled frame)."""
    placed = [f.vertices @ gt[f.name][:3, :3].T + gt[f.name][:3, 3] for f in frags]
    trees = [cKDTree(p) for p in placed]
    out = []
    for i, p in enumerate(placed):
        near = np.zeros(len(p), bool)
        for j, tree in enumerate(trees):
            if j != i:
                near |= tree.query(p, distance_upper_bound=band)[0] < band
        out.append(near)
    return out


def _vertex_normals(frag: Fragment) -> np.ndarray:
    return np.asarray(trimesh.Trimesh(frag.vertices, frag.faces, process=False).vertex_normals)


def variant(name: str, points: int, rng: np.random.Generator) -> Callable[[list[Fragment], dict[str, np.ndarray]], list[Fragment]]:
    def cloud(frags: list[Fragment], gt: dict[str, np.ndarray], normals: bool) -> list[Fragment]:
        out = []
        for f in frags:
            mesh = trimesh.Trimesh(f.vertices, f.faces, process=False)
            pts, face = trimesh.sample.sample_surface(mesh, points, seed=rng)
            out.append(Fragment(f.name, np.asarray(pts), None, mesh.face_normals[face] if normals else None))
        return out

    def noise(frags: list[Fragment], gt: dict[str, np.ndarray]) -> list[Fragment]:
        sigma = NOISE * _extent(frags, gt)
        return [Fragment(f.name, f.vertices + rng.normal(0, sigma, f.vertices.shape), f.faces) for f in frags]

    def fracture_faces(frags: list[Fragment], gt: dict[str, np.ndarray], erode: bool) -> list[Fragment]:
        extent = _extent(frags, gt)
        near = _fracture_vertices(frags, gt, FRACTURE_BAND * extent)
        out = []
        for f, mask in zip(frags, near):
            v = f.vertices.copy()
            if erode:
                v[mask] -= ERODE * extent * _vertex_normals(f)[mask]
            else:
                v[mask] += rng.normal(0, ERODE * extent, (int(mask.sum()), 3))
            out.append(Fragment(f.name, v, f.faces))
        return out

    table = {"mesh": lambda fr, gt: fr, "cloud + normals": lambda fr, gt: cloud(fr, gt, True), "cloud without normals": lambda fr, gt: cloud(fr, gt, False),
             "noise 0.2 %": noise, "eroded fracture": lambda fr, gt: fracture_faces(fr, gt, True),
             "jittered fracture": lambda fr, gt: fracture_faces(fr, gt, False)}
    return table[name]


VARIANTS = ("mesh", "cloud + normals", "cloud without normals", "noise 0.2 %", "eroded fracture", "jittered fracture")


def run_variant(instance: Path, name: str, out: Path, checkpoint: Path, points: int, seed: int) -> dict[str, Any]:
    done = out / "result.json"
    if done.is_file():
        return json.loads(done.read_text())
    frags, gt = _pieces(instance)
    changed = variant(name, points, np.random.default_rng(seed))(frags, gt)
    pieces = out / "pieces"
    names = {f.name: f.name if f.faces is not None else Path(f.name).with_suffix(".ply").name for f in changed}
    for f in changed:  # each piece keeps its frame, so the scramble's ground truth still holds
        save_mesh(f, pieces / names[f.name])
    write_poses(pieces / GT_FILE, {names[n]: t for n, t in gt.items()})
    start = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        run = checkpoint.parent if (checkpoint.parent / "resolved.yaml").is_file() else None  # a point folder: its eval settings
        assemble([str(pieces)], checkpoint, out / "assembly", load_plugins().registry, seed=0, run=run, force=True)
    seconds = time.perf_counter() - start
    s = score_instance(pieces, out / "assembly" / "poses.json", pieces / GT_FILE, "garf", 5000, 0)
    row = {"PA": s["PA"], "RMSE_R": s["RMSE_R"], "RMSE_T": s["RMSE_T"], "seconds": seconds}
    atomic_write_text(done, json.dumps(row))
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", type=Path, required=True)
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--split", type=Path, default=None)
    parser.add_argument("--objects", type=int, default=4)
    parser.add_argument("--points", type=int, default=40000, help="points per piece of the point-cloud variants")
    parser.add_argument("--variants", default=",".join(VARIANTS))
    parser.add_argument("--work", type=Path, default=Path("runs/real_robustness"))
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    root = args.data.resolve()
    cases = find_cases(root, args.split)
    step = max(1, len(cases) // args.objects)
    cases = cases[::step][: args.objects]  # spread over the families
    table: dict[str, Any] = {}
    for name in [v for v in args.variants.split(",") if v]:
        rows = []
        for n, case in enumerate(cases):
            work = args.work / case_name(root, case).replace("/", "__")
            row = run_variant(scrambled(case, work, 0), name, work / name.replace(" ", "_").replace("%", "pc").replace(",", ""), args.checkpoint,
                              args.points, n)
            rows.append(row)
            print(f"{name} {case_name(root, case)}: PA {row['PA']:.3f} RMSE(R) {row['RMSE_R']:.1f} {row['seconds']:.1f} s", flush=True)
        table[name] = summarise(rows) | {"objects": [case_name(root, c) for c in cases], "PA_per_object": [r["PA"] for r in rows]}
    if args.json:
        atomic_write_text(args.json, json.dumps(table, indent=1) + "\n")
    print("| input | PA (%) [95 % CI] | RMSE(R) (°) | RMSE(T) | s / assembly | all pieces right |\n|---|---:|---:|---:|---:|---:|")
    for name, s in table.items():
        print(f"| {name} | {100 * s['PA']:.1f} [{100 * s['PA_lo']:.1f}, {100 * s['PA_hi']:.1f}] | {s['RMSE_R']:.1f} | {s['RMSE_T']:.3f} | "
              f"{s['seconds']:.1f} | {s['all_right']}/{s['n']} |")


if __name__ == "__main__":
    main()
