"""``preview.png``: posed fragments drawn offscreen (matplotlib Agg: no display, no GPU).

One row per view (e.g. the input pieces, the assembly, the ground truth), two viewpoints per row,
fragments coloured as in the GLB. Rows share nothing but the colours; each is framed on its own
points with equal axis scales, so shapes are not distorted.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from sare.fragments import Fragment
from sare.viz.colors import PALETTE
from sare.viz.files import save_figure

#: (elevation, azimuth) in degrees of the two viewpoints, half a turn apart
VIEWPOINTS = ((22.0, -60.0), (22.0, 120.0))


def surface_points(fragments: Sequence[Fragment], total: int = 6000, seed: int = 0) -> list[np.ndarray]:
    """Per fragment, points in its own frame: area-proportional surface samples of meshes
    (at least 50 each, seeded), a seeded subset of a point cloud's vertices."""
    import trimesh

    rng = np.random.default_rng(seed)
    areas = [trimesh.Trimesh(f.vertices, f.faces, process=False).area if f.is_mesh else 0.0 for f in fragments]
    mesh_area = sum(areas) or 1.0
    out = []
    for i, (frag, area) in enumerate(zip(fragments, areas, strict=True)):
        count = max(50, round(total * area / mesh_area)) if frag.is_mesh else min(len(frag.vertices), total // len(fragments))
        if frag.is_mesh:
            pts, _ = trimesh.sample.sample_surface(trimesh.Trimesh(frag.vertices, frag.faces, process=False), count, seed=seed + i)
        else:
            pts = frag.vertices[rng.choice(len(frag.vertices), size=count, replace=False)]
        out.append(np.asarray(pts, dtype=np.float64))
    return out


def write_preview(
    path: Path,
    fragments: Sequence[Fragment],
    views: Mapping[str, Mapping[str, np.ndarray]],
    title: str | None = None,
    points: Sequence[np.ndarray] | None = None,
    notes: Mapping[str, str] | None = None,
    anchor: str | None = None,
) -> Path:
    """Render each ``views[label]`` (fragment name -> own->assembled pose) from two viewpoints.

    ``points``: per-fragment own-frame points to draw (default :func:`surface_points`);
    ``notes``: text after a fragment's name in the legend (e.g. its confidence); ``anchor``: that
    fragment's legend marker is a star, its name says "anchor", and it is drawn with dark edges.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    pts = list(points) if points is not None else surface_points(fragments)
    fig = plt.figure(figsize=(8.0, 3.5 * len(views) + 0.6))
    for row, (label, poses) in enumerate(views.items()):
        placed = []
        for frag, p in zip(fragments, pts, strict=True):
            T = np.asarray(poses[frag.name], dtype=np.float64)
            placed.append(p @ T[:3, :3].T + T[:3, 3])
        every = np.concatenate(placed)
        center = (every.max(0) + every.min(0)) / 2
        half = float((every.max(0) - every.min(0)).max()) / 2 * 1.05 or 1.0
        for col, (elev, azim) in enumerate(VIEWPOINTS):
            ax = fig.add_subplot(len(views), 2, 2 * row + col + 1, projection="3d")
            for i, (frag, q) in enumerate(zip(fragments, placed, strict=True)):
                mark = {"s": 3.0, "edgecolors": "black", "linewidths": 0.15} if frag.name == anchor else {"s": 1.5, "linewidths": 0}
                ax.scatter(q[:, 0], q[:, 1], q[:, 2], color=PALETTE[i % len(PALETTE)] / 255.0, depthshade=True, **mark)
            for axis, c in zip("xyz", center, strict=True):
                getattr(ax, f"set_{axis}lim")(c - half, c + half)
            ax.set_box_aspect((1, 1, 1))
            ax.view_init(elev=elev, azim=azim)
            ax.set_xticklabels([]), ax.set_yticklabels([]), ax.set_zticklabels([])
            ax.set_title(f"{label} (azimuth {azim:g}°)", fontsize=10)
    handles = [Line2D([], [], marker="*" if f.name == anchor else "o", markersize=10 if f.name == anchor else 6, linestyle="",
                      color=PALETTE[i % len(PALETTE)] / 255.0, label=legend_label(f.name, anchor, notes))
               for i, f in enumerate(fragments)]
    columns = min(len(handles), 3 if notes else 6)  # longer labels with notes: fewer per row
    fig.legend(handles=handles, loc="lower center", ncol=columns, fontsize=8, frameon=False)
    if title:
        fig.suptitle(title, fontsize=11)
    fig.tight_layout(rect=(0, 0.04 + 0.02 * ((len(handles) - 1) // columns), 1, 0.97 if title else 1))
    return save_figure(fig, path)


def legend_label(name: str, anchor: str | None, notes: Mapping[str, str] | None) -> str:
    """``piece_1.obj (anchor)``, ``piece_2.obj: confidence 0.25``."""
    if name == anchor:
        return f"{name} (anchor)"
    note = (notes or {}).get(name)
    return f"{name}: {note}" if note else name
