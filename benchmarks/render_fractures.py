"""Pictures of generated fractures and the roughness of their fracture surfaces.

    python benchmarks/render_fractures.py [fractures] [--out docs/fractures.png]      # exploded objects (voronoi)
    python benchmarks/render_fractures.py surfaces [--out docs/fracture_surfaces.png]  # planar / voronoi / rough
    python benchmarks/render_fractures.py shapes [--out docs/shapes.png]              # one object per family
    python benchmarks/render_fractures.py roughness [--objects 16] [--json FILE]      # the roughness table

``roughness``: RMS distance of contact-patch points from their local plane
(:func:`sare_fracture.roughness.patch_roughness`) at two radii, per fracturer, over the same
objects (the classic families in turn, seeds 0..), K = 4; seconds per fracture as measured here.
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
from mpl_toolkits.mplot3d.art3d import Poly3DCollection  # noqa: E402
from sare_fracture.roughness import patch_roughness  # noqa: E402

from sare.data.shapes import ALL_FAMILIES, FAMILIES, category, make_shape  # noqa: E402
from sare.plugins import load_plugins  # noqa: E402

EXPLODED = ("vase", "bowl", "mug", "bottle", "box")
FRACTURERS = ("planar", "voronoi", "rough")
RADII = (0.02, 0.1)


def draw(ax, pieces, explode: float, title: str, view: tuple[float, float] = (22, -60), light: np.ndarray | None = None) -> None:
    colours = plt.get_cmap("tab10")
    centre = np.mean([p.vertices.mean(axis=0) for p in pieces], axis=0)
    light = np.array([0.4, -0.5, 0.8]) if light is None else light
    light = light / np.linalg.norm(light)
    for i, piece in enumerate(pieces):
        offset = explode * (piece.center_mass - centre)
        shade = 0.35 + 0.65 * np.abs(piece.face_normals @ light)
        base = np.array(colours(i % 10)[:3])
        rgb = base * shade[:, None]
        if "neighbour" in piece.face_attributes:  # fracture faces lighter
            fracture = piece.face_attributes["neighbour"] >= 0
            rgb = np.where(fracture[:, None], base * 0.75 + 0.25, base) * shade[:, None]
        ax.add_collection3d(Poly3DCollection(piece.triangles + offset, facecolors=np.clip(rgb, 0, 1), linewidths=0))
    allv = np.vstack([p.vertices + explode * (p.center_mass - centre) for p in pieces])
    mid, lim = (allv.min(axis=0) + allv.max(axis=0)) / 2, 0.5 * float(np.ptp(allv, axis=0).max())
    ax.set(xlim=(mid[0] - lim, mid[0] + lim), ylim=(mid[1] - lim, mid[1] + lim), zlim=(mid[2] - lim, mid[2] + lim))
    ax.set_title(title, fontsize=9)
    ax.set_box_aspect((1, 1, 1))
    ax.view_init(elev=view[0], azim=view[1])
    ax.set_axis_off()


def facing(piece) -> tuple[tuple[float, float], np.ndarray]:
    """A view looking straight at a piece's fracture surfaces, and a grazing light for them."""
    inner = piece.face_attributes["neighbour"] >= 0
    n = (piece.face_normals[inner] * piece.area_faces[inner, None]).sum(axis=0)
    n /= np.linalg.norm(n)
    side = np.cross(n, [0.0, 0.0, 1.0] if abs(n[2]) < 0.9 else [1.0, 0.0, 0.0])
    light = 0.45 * n + side / np.linalg.norm(side)  # grazing: relief shows as light and shadow
    return (float(np.degrees(np.arcsin(n[2]))), float(np.degrees(np.arctan2(n[1], n[0])))), light


def fracture(name: str, mesh, k: int, seed: int):
    return load_plugins().registry.build("fracturer", {"name": name}, key="fracturer").fracture(mesh, k, seed=seed)


def fractures_figure(out: Path, pieces: int, seed: int) -> None:
    fig = plt.figure(figsize=(12, 8), dpi=110)
    for n, family in enumerate(EXPLODED):
        mesh = make_shape(family, np.random.default_rng(seed + n))
        draw(fig.add_subplot(2, 3, n + 1, projection="3d"), fracture("voronoi", mesh, pieces, seed + n), 0.6, f"{family}, K={pieces}")
    piece = fracture("voronoi", make_shape("blob", np.random.default_rng(seed)), 3, seed)[0]
    view, _ = facing(piece)
    draw(fig.add_subplot(2, 3, 6, projection="3d"), [piece], 0.0, "blob piece: its fracture surfaces", view)
    fig.suptitle("sare voronoi fracturer (defaults): exploded pieces, fracture faces lighter")
    save_figure(fig, out)


def surfaces_figure(out: Path, seed: int) -> None:
    objects = (("blob", 3), ("mug", 4), ("rock", 4))
    fig = plt.figure(figsize=(12, 12), dpi=110)
    for row, (family, k) in enumerate(objects):
        mesh = make_shape(family, np.random.default_rng(seed))
        for col, name in enumerate(FRACTURERS):
            pieces = fracture(name, mesh, k, seed)
            biggest = max(pieces, key=lambda p: float(p.area_faces[p.face_attributes["neighbour"] >= 0].sum()))
            view, light = facing(biggest)
            (small, large), _ = patch_roughness(pieces, RADII)
            title = f"{name}: {family} piece\nRMS {1e3 * small:.2f} / {1e3 * large:.2f} (x1e-3) at r = {RADII[0]} / {RADII[1]}"
            draw(fig.add_subplot(3, 3, 3 * row + col + 1, projection="3d"), [biggest], 0.0, title, view, light)
    fig.suptitle("Fracture surfaces seen head-on under a grazing light (object bounding box = 1)")
    save_figure(fig, out)


def shapes_figure(out: Path, seed: int) -> None:
    cols = 6
    rows = -(-len(ALL_FAMILIES) // cols)
    fig = plt.figure(figsize=(2.2 * cols, 2.4 * rows), dpi=100)
    for n, family in enumerate(ALL_FAMILIES):
        mesh = make_shape(family, np.random.default_rng(seed))
        mark = "" if family in FAMILIES else " (new)"
        draw(fig.add_subplot(rows, cols, n + 1, projection="3d"), [mesh], 0.0, f"{family} / {category(family)}{mark}")
    fig.suptitle(f"sare's {len(ALL_FAMILIES)} shape families (seed {seed}); classic = the first eight")
    save_figure(fig, out)


def roughness_table(objects: int, pieces: int, json_path: str | None) -> None:
    rows = []
    for name in FRACTURERS:
        small, large, seconds, faces = [], [], [], []
        for i in range(objects):
            mesh = make_shape(FAMILIES[i % len(FAMILIES)], np.random.default_rng(i // len(FAMILIES)))
            start = time.perf_counter()
            parts = fracture(name, mesh, pieces, i)
            seconds.append(time.perf_counter() - start)
            faces.append(sum(len(p.faces) for p in parts))
            (s, big), _ = patch_roughness(parts, RADII, seed=i)
            small.append(s)
            large.append(big)
        rows.append({"fracturer": name, "objects": objects, "pieces": pieces, f"rms_r{RADII[0]}": float(np.mean(small)),
                     f"rms_r{RADII[0]}_sd": float(np.std(small)), f"rms_r{RADII[1]}": float(np.mean(large)),
                     f"rms_r{RADII[1]}_sd": float(np.std(large)), "ratio": float(np.mean(small) / np.mean(large)),
                     "seconds_per_fracture": float(np.median(seconds)), "faces_per_fracture": float(np.mean(faces))})
    print(f"| fracturer | RMS at r = {RADII[0]} | RMS at r = {RADII[1]} | small / large | s per fracture (median) | faces per fracture |")
    print("|---|---:|---:|---:|---:|---:|")
    for r in rows:
        print(f"| {r['fracturer']} | {r[f'rms_r{RADII[0]}']:.2e} ± {r[f'rms_r{RADII[0]}_sd']:.1e} | {r[f'rms_r{RADII[1]}']:.2e} ± "
              f"{r[f'rms_r{RADII[1]}_sd']:.1e} | {r['ratio']:.2f} | {r['seconds_per_fracture']:.2f} | {r['faces_per_fracture']:.0f} |")
    if json_path:
        Path(json_path).write_text(json.dumps(rows, indent=2) + "\n")


def save_figure(fig, out: Path) -> None:
    """Lay out, write (making the folder) and name the file written."""
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    print(f"wrote {out}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("what", nargs="?", default="fractures", choices=("fractures", "surfaces", "shapes", "roughness"))
    parser.add_argument("--out", default=None, help="picture file (default docs/<what>.png)")
    parser.add_argument("--pieces", type=int, default=None, help="pieces per fracture (fractures: 6, roughness: 4)")
    parser.add_argument("--objects", type=int, default=16, help="roughness: objects per fracturer")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", default=None, help="roughness: also write the rows here")
    args = parser.parse_args()
    out = Path(args.out or {"fractures": "docs/fractures.png", "surfaces": "docs/fracture_surfaces.png", "shapes": "docs/shapes.png"}.get(args.what, ""))
    if args.what == "fractures":
        fractures_figure(out, args.pieces or 6, args.seed)
    elif args.what == "surfaces":
        surfaces_figure(out, args.seed)
    elif args.what == "shapes":
        shapes_figure(out, args.seed)
    else:
        roughness_table(args.objects, args.pieces or 4, args.json)


if __name__ == "__main__":
    main()
