"""Render a few generated fractured objects, exploded and coloured per fragment, to docs/fractures.png.

    python benchmarks/render_fractures.py [--out docs/fractures.png] [--pieces 6] [--seed 0]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from mpl_toolkits.mplot3d.art3d import Poly3DCollection  # noqa: E402

from sare.data.shapes import make_shape  # noqa: E402
from sare.plugins import registry  # noqa: E402

FAMILIES = ("vase", "bowl", "mug", "bottle", "box")


def draw(ax, pieces, explode: float, title: str, view: tuple[float, float] = (22, -60)) -> None:
    colours = plt.get_cmap("tab10")
    centre = np.mean([p.vertices.mean(axis=0) for p in pieces], axis=0)
    light = np.array([0.4, -0.5, 0.8]) / np.linalg.norm([0.4, -0.5, 0.8])
    for i, piece in enumerate(pieces):
        offset = explode * (piece.center_mass - centre)
        tris = piece.triangles + offset
        shade = 0.35 + 0.65 * np.abs(piece.face_normals @ light)
        base = np.array(colours(i % 10)[:3])
        fracture = piece.face_attributes["neighbour"] >= 0
        rgb = np.where(fracture[:, None], base * 0.75 + 0.25, base) * shade[:, None]
        ax.add_collection3d(Poly3DCollection(tris, facecolors=np.clip(rgb, 0, 1), linewidths=0))
    allv = np.vstack([p.vertices + explode * (p.center_mass - centre) for p in pieces])
    mid, lim = (allv.min(axis=0) + allv.max(axis=0)) / 2, 0.5 * float(np.ptp(allv, axis=0).max())
    ax.set(xlim=(mid[0] - lim, mid[0] + lim), ylim=(mid[1] - lim, mid[1] + lim), zlim=(mid[2] - lim, mid[2] + lim), title=title)
    ax.set_box_aspect((1, 1, 1))
    ax.view_init(elev=view[0], azim=view[1])
    ax.set_axis_off()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="docs/fractures.png")
    parser.add_argument("--pieces", type=int, default=6)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    fracturer = registry().build("fracturer", {"name": "voronoi"}, key="fracturer")
    fig = plt.figure(figsize=(12, 8), dpi=110)
    for n, family in enumerate(FAMILIES):
        mesh = make_shape(family, np.random.default_rng(args.seed + n))
        pieces = fracturer.fracture(mesh, args.pieces, seed=args.seed + n)
        draw(fig.add_subplot(2, 3, n + 1, projection="3d"), pieces, 0.6, f"{family}, K={len(pieces)}")
    blob = make_shape("blob", np.random.default_rng(args.seed))
    piece = fracturer.fracture(blob, 3, seed=args.seed)[0]
    inner = piece.face_attributes["neighbour"] >= 0
    n = (piece.face_normals[inner] * piece.area_faces[inner, None]).sum(axis=0)
    n /= np.linalg.norm(n)
    view = (float(np.degrees(np.arcsin(n[2]))), float(np.degrees(np.arctan2(n[1], n[0]))))
    draw(fig.add_subplot(2, 3, 6, projection="3d"), [piece], 0.0, "blob piece: its fracture surfaces", view)
    fig.suptitle("sare voronoi fracturer (defaults): exploded pieces, fracture faces lighter")
    fig.tight_layout()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
