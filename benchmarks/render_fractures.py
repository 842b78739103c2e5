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

FAMILIES = ("vase", "bowl", "mug", "bottle", "blob", "box")


def draw(ax, pieces, explode: float, title: str) -> None:
    colours = plt.get_cmap("tab10")
    centre = np.mean([p.vertices.mean(axis=0) for p in pieces], axis=0)
    light = np.array([0.4, -0.5, 0.8]) / np.linalg.norm([0.4, -0.5, 0.8])
    for i, piece in enumerate(pieces):
        offset = explode * (piece.center_mass - centre)
        tris = piece.triangles + offset
        shade = 0.45 + 0.55 * np.abs(piece.face_normals @ light)
        base = np.array(colours(i % 10)[:3])
        fracture = piece.face_attributes["neighbour"] >= 0
        rgb = np.where(fracture[:, None], base * 0.75 + 0.25, base) * shade[:, None]
        ax.add_collection3d(Poly3DCollection(tris, facecolors=np.clip(rgb, 0, 1), linewidths=0))
    lim = 0.5 * (1 + explode)
    ax.set(xlim=(-lim, lim), ylim=(-lim, lim), zlim=(-lim, lim), title=title)
    ax.set_box_aspect((1, 1, 1))
    ax.view_init(elev=22, azim=-60)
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
    fig.suptitle("sare voronoi fracturer (roughness 0.08): exploded pieces, fracture faces lighter")
    fig.tight_layout()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
