"""How close each fracturer's pieces are to real Breaking Bad breaks.

    python benchmarks/fracture_stats.py [--objects 6] [--json FILE] [--picture docs/results/fracture_stats/modes_vs_real.png]

Real: the Breaking Bad everyday pieces in ``../shared/data/real/rpf_demo/everyday`` (``--real``) (PLY, in the
assembled frame; BeerBottle K = 4, Bowl K = 3). A real piece's fracture faces are those whose
centroid lies within ``TOUCH`` (object size = 1) of another piece's surface, labelled with that piece.
Generated: for each real object, ``--objects`` objects of the same family (bottle, bowl; seeds
0..), each broken by ``modes``, ``voronoi`` and ``rough`` (their defaults) into the same K.
Every object is scaled so its bounding box's largest side is 1. Statistics, pooled per source:

- roughness at r = ``RADII``: per neighbourhood of a fracture-surface sample, the RMS distance of
  the fracture samples within r from their least-squares plane (32 neighbourhoods per patch);
- dihedral angle between adjacent fracture faces of a piece (degrees);
- piece volume / object volume; piece count (K is a setting of every fracturer: equal by
  construction, reported for completeness).

Distance to real = the 1D Wasserstein (earth mover's) distance between the pooled distributions,
with a 95 % bootstrap interval over the generated objects. Seconds per fracture are measured here.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import trimesh  # noqa: E402
from render_fractures import save_figure  # noqa: E402
from sare_fracture.roughness import _sample  # noqa: E402  (area-uniform samples of chosen faces, as the fracturers' roughness check draws them)
from scipy.spatial import cKDTree  # noqa: E402
from scipy.stats import wasserstein_distance  # noqa: E402

from sare.data.shapes import make_shape  # noqa: E402
from sare.plugins import load_plugins  # noqa: E402

REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "real" / "rpf_demo" / "everyday"
REAL_FAMILY = {"BeerBottle": "bottle", "Bowl": "bowl"}
FRACTURERS = ("modes", "voronoi", "rough")
RADII = (0.02, 0.06)
TOUCH = 2e-3
STATS = ("rough_small", "rough_large", "dihedral", "volume", "count")


def normalise(pieces: list[trimesh.Trimesh]) -> list[trimesh.Trimesh]:
    lo = np.min([p.bounds[0] for p in pieces], axis=0)
    hi = np.max([p.bounds[1] for p in pieces], axis=0)
    scale = float(np.max(hi - lo))
    out = []
    for p in pieces:
        q = trimesh.Trimesh((p.vertices - (lo + hi) / 2) / scale, p.faces, process=False)
        if "neighbour" in p.face_attributes:
            q.face_attributes["neighbour"] = p.face_attributes["neighbour"]
        out.append(q)
    return out


def label_fracture_faces(pieces: list[trimesh.Trimesh], touch: float = TOUCH) -> None:
    """``face_attributes["neighbour"]``: the piece whose surface a face's centroid touches, else -1."""
    rng = np.random.default_rng(0)
    trees = [cKDTree(_sample(p, np.arange(len(p.faces)), max(20000, int(4e5 * p.area)), rng)) for p in pieces]
    for i, p in enumerate(pieces):
        best = np.full(len(p.faces), np.inf)
        label = np.full(len(p.faces), -1)
        for j, tree in enumerate(trees):
            if j != i:
                d = tree.query(p.triangles_center)[0]
                closer = (d < touch) & (d < best)
                best[closer], label[closer] = d[closer], j
        p.face_attributes["neighbour"] = label


def roughness(pieces: list[trimesh.Trimesh], radius: float, rng: np.random.Generator, density: float = 40000.0, centres: int = 32, min_points: int = 20) -> list[float]:
    """RMS plane residual of each fracture-sample neighbourhood of radius ``radius``."""
    out: list[float] = []
    for i, piece in enumerate(pieces):
        label = piece.face_attributes["neighbour"]
        for j in np.unique(label[label > i]):
            faces = np.flatnonzero(label == j)
            count = int(density * float(piece.area_faces[faces].sum()))
            if count < 4 * min_points:
                continue
            pts = _sample(piece, faces, count, rng)
            tree = cKDTree(pts)
            for c in rng.choice(count, size=min(centres, count), replace=False):
                near = pts[tree.query_ball_point(pts[c], radius)]
                if len(near) >= min_points:
                    centred = near - near.mean(axis=0)
                    normal = np.linalg.svd(centred, full_matrices=False)[2][-1]
                    out.append(float(np.sqrt(np.mean((centred @ normal) ** 2))))
    return out


def dihedral(pieces: list[trimesh.Trimesh]) -> list[float]:
    """Angles (degrees) between the normals of adjacent fracture faces of each piece."""
    out: list[float] = []
    for piece in pieces:
        fracture = piece.face_attributes["neighbour"] >= 0
        pairs = piece.face_adjacency
        both = fracture[pairs[:, 0]] & fracture[pairs[:, 1]]
        out.extend(np.degrees(piece.face_adjacency_angles[both]).tolist())
    return out


def stats(pieces: list[trimesh.Trimesh], rng: np.random.Generator) -> dict[str, list[float]]:
    pieces = normalise(pieces)
    volumes = np.array([p.volume for p in pieces])
    return {
        "rough_small": roughness(pieces, RADII[0], rng),
        "rough_large": roughness(pieces, RADII[1], rng),
        "dihedral": dihedral(pieces),
        "volume": (volumes / volumes.sum()).tolist(),
        "count": [float(len(pieces))],
    }


def real_sets(root: Path) -> list[tuple[str, list[trimesh.Trimesh]]]:
    sets = []
    for cat in sorted(REAL_FAMILY):
        for folder in sorted((root / "everyday" / cat).glob("*/fractured_*")):
            pieces = normalise([trimesh.load(p, force="mesh", process=False) for p in sorted(folder.glob("*.ply"))])
            label_fracture_faces(pieces)
            sets.append((cat, pieces))
    return sets


def _pool(per_object: list[dict[str, list[float]]], key: str) -> np.ndarray:
    return np.concatenate([np.asarray(o[key], dtype=float) for o in per_object])


def distance(gen: list[dict[str, list[float]]], real: list[dict[str, list[float]]], key: str, boot: int, rng: np.random.Generator) -> tuple[float, float, float]:
    """Wasserstein distance of the pooled distributions, and a 95 % bootstrap interval over generated objects."""
    target = _pool(real, key)
    point = wasserstein_distance(_pool(gen, key), target)
    draws = [wasserstein_distance(_pool([gen[i] for i in rng.integers(0, len(gen), len(gen))], key), target) for _ in range(boot)]
    return float(point), float(np.percentile(draws, 2.5)), float(np.percentile(draws, 97.5))


def picture(out: Path, real: list[tuple[str, list[trimesh.Trimesh]]], generated: dict[str, list[trimesh.Trimesh]]) -> None:
    from render_fractures import draw, facing

    fig = plt.figure(figsize=(12, 9), dpi=110)
    cat, pieces = next(s for s in real if s[0] == "Bowl")
    gen = generated["modes"]
    draw(fig.add_subplot(2, 2, 1, projection="3d"), pieces, 0.5, f"real Breaking Bad {cat} (K = {len(pieces)}), exploded")
    draw(fig.add_subplot(2, 2, 2, projection="3d"), gen, 0.5, f"sare modes: a generated bowl (K = {len(gen)}), exploded")
    for col, (name, group) in enumerate((("real Breaking Bad", pieces), ("sare modes", gen))):
        piece = max(group, key=lambda p: float(p.area_faces[p.face_attributes["neighbour"] >= 0].sum()))
        view, light = facing(piece)
        draw(fig.add_subplot(2, 2, 3 + col, projection="3d"), [piece], 0.0, f"{name}: a piece, its fracture surface head-on", view, light)
    fig.suptitle("Real Breaking Bad fracture (left) beside a sare `modes` fracture (right); fracture faces lighter")
    save_figure(fig, out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects", type=int, default=6, help="generated objects per real object")
    parser.add_argument("--boot", type=int, default=500, help="bootstrap draws for the intervals")
    parser.add_argument("--json", default=None, help="also write the rows here")
    parser.add_argument("--picture", default=None, help="write the real-beside-modes picture here")
    parser.add_argument("--real", type=Path, default=REAL, help="the rpf_demo everyday folder (default: ../shared/data/real/rpf_demo/everyday beside the checkout)")
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    real = real_sets(args.real)
    if not real:
        raise SystemExit(f"no Breaking Bad pieces under {args.real}/everyday/{{BeerBottle,Bowl}}; pass --real DIR")
    real_stats = [stats(p, rng) for _, p in real]
    registry = load_plugins().registry
    rows, shown = [], {}
    for name in FRACTURERS:
        fracturer = registry.build("fracturer", {"name": name}, key="fracturer")
        per_object, seconds = [], []
        for cat, pieces in real:
            for s in range(args.objects):
                mesh = make_shape(REAL_FAMILY[cat], np.random.default_rng(s))
                start = time.perf_counter()
                broken = fracturer.fracture(mesh, len(pieces), seed=s)
                seconds.append(time.perf_counter() - start)
                per_object.append(stats(broken, rng))
                if cat == "Bowl" and s == 0:
                    shown[name] = normalise(broken)
        row = {"fracturer": name, "objects": len(per_object), "seconds_per_fracture_median": float(np.median(seconds)),
               "seconds_per_fracture_max": float(np.max(seconds))}
        for key in STATS:
            row[key] = float(np.median(_pool(per_object, key)))
            row[f"{key}_w"], row[f"{key}_lo"], row[f"{key}_hi"] = distance(per_object, real_stats, key, args.boot, rng)
        rows.append(row)
    real_row = {"fracturer": "real (Breaking Bad)", "objects": len(real), **{k: float(np.median(_pool(real_stats, k))) for k in STATS}}
    labels = {"rough_small": f"roughness r={RADII[0]}", "rough_large": f"roughness r={RADII[1]}", "dihedral": "dihedral (deg)",
              "volume": "piece volume / total", "count": "pieces"}
    print("Median of each statistic; in brackets the Wasserstein distance to the real distribution [95 % bootstrap interval]")
    print("| source | objects | " + " | ".join(labels[k] for k in STATS) + " | s per fracture (median / max) |")
    print("|---|---:|" + "---:|" * len(STATS) + "---:|")
    print(f"| {real_row['fracturer']} | {real_row['objects']} | " + " | ".join(f"{real_row[k]:.3g}" for k in STATS) + " | |")
    for r in rows:
        cells = [f"{r[k]:.3g} ({r[f'{k}_w']:.3g} [{r[f'{k}_lo']:.3g}, {r[f'{k}_hi']:.3g}])" for k in STATS]
        print(f"| {r['fracturer']} | {r['objects']} | " + " | ".join(cells) + f" | {r['seconds_per_fracture_median']:.2f} / {r['seconds_per_fracture_max']:.2f} |")
    closest = {k: min(rows, key=lambda r: r[f"{k}_w"])["fracturer"] for k in STATS}
    print("closest to real per statistic: " + ", ".join(f"{labels[k]}: {v}" for k, v in closest.items()))
    if args.json:
        Path(args.json).write_text(json.dumps({"real": real_row, "rows": rows, "closest": closest}, indent=2) + "\n")
    if args.picture:
        picture(Path(args.picture), real, shown)


if __name__ == "__main__":
    main()
