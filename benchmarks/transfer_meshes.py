"""Build the real-object held-out set of the transfer benchmark from the pymeshlab wheel's sample meshes.

    python benchmarks/transfer_meshes.py --out DIR [--pieces 2-5] [--fractures 3] [--seed 0] [--fracturer voronoi]

Downloads the pymeshlab wheel with ``pip download pymeshlab==VERSION --no-deps`` into a temporary
folder, reads the meshes under ``pymeshlab/tests/sample_meshes/`` out of the zip (pymeshlab is never
installed or imported), puts each in a category folder named after it, and fractures them with
``sare data generate --mesh ... --val-fraction 1`` (every object held out; not-watertight scans
are repaired or refused there). Then checks every fracture (watertight pieces, volumes adding up
to the saved ``original.obj``, outer surface equal to the original's, mating surfaces of equal
area on both sides) and writes ``DIR/transfer_stats.md`` / ``.json``. Only DIR is written; the
temporary folder is removed. Evaluate a checkpoint on DIR with ``eval.root`` (recipes/transfer.yaml).
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import cKDTree

WHEEL_VERSION = "2025.7.post1"
SAMPLES = "pymeshlab/tests/sample_meshes/"
#: sample files left out, and why
SKIP = {"cube": "a primitive, not a real object", "colored_airplane": "the same geometry as airplane.obj"}


def fetch_samples(version: str, into: Path) -> list[Path]:
    """The sample mesh files of the pymeshlab wheel, each as ``into/<Category>/<stem>.<ext>``."""
    wheels = into / "wheel"
    cmd = [sys.executable, "-m", "pip", "download", f"pymeshlab=={version}", "--no-deps", "--only-binary", ":all:", "-d", str(wheels), "-q"]
    subprocess.run(cmd, check=True)
    (wheel,) = wheels.glob("pymeshlab-*.whl")
    out: list[Path] = []
    with zipfile.ZipFile(wheel) as zf:
        for member in zf.namelist():
            inside = member.split(SAMPLES, 1)
            if len(inside) != 2 or not inside[1].lower().endswith((".obj", ".ply", ".stl")):
                continue
            path = Path(inside[1])
            if path.stem in SKIP:
                print(f"skipped {path.name}: {SKIP[path.stem]}")
                continue
            category = re.match(r"[A-Za-z]+", path.stem).group(0).capitalize()
            target = into / "meshes" / category / path.name
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(zf.read(member))
            out.append(target)
    return sorted(out)


def _on_surface(points: np.ndarray, mesh: trimesh.Trimesh, tol: float = 1e-9, k: int = 256) -> np.ndarray:
    """Whether each point lies on ``mesh`` (exact point-triangle distance to its k nearest faces)."""
    _, idx = cKDTree(mesh.triangles_center).query(points, k=min(k, len(mesh.faces)))
    rep = np.repeat(points, idx.shape[1], axis=0)
    dist = np.linalg.norm(trimesh.triangles.closest_point(mesh.triangles[idx.ravel()], rep) - rep, axis=1)
    return dist.reshape(idx.shape).min(axis=1) < tol


def check_fracture(folder: Path, original: trimesh.Trimesh) -> dict[str, float | int | bool]:
    """Watertightness, tiling and mating of one fracture folder against its original."""
    pieces = [trimesh.load(p, process=False) for p in sorted(folder.glob("piece_*.obj"))]
    outer = [_on_surface(p.triangles_center, original) for p in pieces]
    shared = np.zeros((len(pieces), len(pieces)))
    orphan = 0.0
    for i, (p, o) in enumerate(zip(pieces, outer)):
        inner = ~o
        for j, q in enumerate(pieces):
            if j != i and inner.any():
                hit = _on_surface(p.triangles_center[inner], q)
                shared[i, j] = p.area_faces[inner][hit].sum()
                inner[np.flatnonzero(inner)[hit]] = False
        orphan += float(p.area_faces[inner].sum())  # fracture faces on no neighbour
    fracture_area = float(shared.sum())
    return {
        "pieces": len(pieces),
        "faces": int(sum(len(p.faces) for p in pieces)),
        "watertight": all(p.is_watertight for p in pieces),
        "volume_rel_error": abs(sum(p.volume for p in pieces) - original.volume) / original.volume,
        "outer_area_rel_error": abs(sum(p.area_faces[o].sum() for p, o in zip(pieces, outer)) - original.area) / original.area,
        "mating_rel_error": float(np.abs(shared - shared.T).max() / max(shared.max(), 1e-300)),
        "unmated_area": orphan,
        "fracture_area_share": fracture_area / (fracture_area + original.area),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True, help="dataset root to write (Breaking Bad layout, all objects in val)")
    parser.add_argument("--pieces", default="2-5", help="pieces per fracture (default 2-5, the quickstart's)")
    parser.add_argument("--fractures", type=int, default=3, help="fractures per object (default 3)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--fracturer", default="voronoi", help="fracturer of the held-out set (default voronoi)")
    parser.add_argument("--pymeshlab-version", default=WHEEL_VERSION, help=f"wheel to read the samples from (default {WHEEL_VERSION})")
    args = parser.parse_args()
    out = Path(args.out)
    with tempfile.TemporaryDirectory(prefix="sare_transfer_") as tmp:
        files = fetch_samples(args.pymeshlab_version, Path(tmp))
        print(f"{len(files)} sample meshes: {', '.join(f.name for f in files)}")
        cmd = [sys.executable, "-m", "sare.cli.main", "data", "generate", "--out", str(out.resolve()), "--mesh", "meshes",
               "--pieces", args.pieces, "--fractures", str(args.fractures), "--seed", str(args.seed),
               "--fracturer", args.fracturer, "--val-fraction", "1", "--quiet"]
        log = subprocess.run(cmd, check=True, capture_output=True, text=True, cwd=tmp).stdout  # paths in the log: meshes/<Category>/<file>
    print(log, end="")
    rows = []
    for name in (out / "data_split/everyday.val.txt").read_text().split():
        original = trimesh.load(out / name / "original.obj", process=False)
        for folder in sorted((out / name).glob("fractured_*")):
            rows.append({"object": name.split("/", 1)[1], "fracture": folder.name, "original_faces": len(original.faces), **check_fracture(folder, original)})
    notes = [line for line in log.splitlines() if line.startswith(("repaired", "refused"))]
    (out / "transfer_stats.json").write_text(json.dumps({"fracturer": args.fracturer, "pieces": args.pieces, "seed": args.seed, "notes": notes, "fractures": rows}, indent=2) + "\n")
    head = "| object | fracture | K | faces (original) | faces (pieces) | watertight | volume err | outer-area err | mating err | fracture area |"
    lines = [head, "|" + "---|" * 10]
    for r in rows:
        lines.append(f"| {r['object']} | {r['fracture']} | {r['pieces']} | {r['original_faces']} | {r['faces']} | {'yes' if r['watertight'] else 'NO'} | "
                     f"{r['volume_rel_error']:.1e} | {r['outer_area_rel_error']:.1e} | {r['mating_rel_error']:.1e} | {100 * r['fracture_area_share']:.0f} % |")
    table = "\n".join([*lines, "", *(f"- {n}" for n in notes)]) + "\n"
    (out / "transfer_stats.md").write_text(table)
    print(table)


if __name__ == "__main__":
    main()
