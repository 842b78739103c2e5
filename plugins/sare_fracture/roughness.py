"""How rough fracture surfaces are: RMS distance of contact-patch points from their local plane.

A contact patch is the part of piece i's surface cut by the facet it shares with piece j
(``face_attributes["neighbour"] == j``). Points are drawn uniformly by area on each patch; around
random centres among them, the points within ``radius`` get a least-squares plane, and the
statistic is the root mean square of their distances to it, pooled over all neighbourhoods of
all patches. A planar cut scores 0 at every radius; a smooth bend scores ~curvature * r**2 (small
at small r); facets and ridges keep it high at small r.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import trimesh
from scipy.spatial import cKDTree


def _sample(piece: trimesh.Trimesh, faces: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
    tris = piece.vertices[piece.faces[faces]]
    area = trimesh.triangles.area(tris)
    pick = rng.choice(len(tris), size=count, p=area / area.sum())
    u, v = rng.random(count), rng.random(count)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    t = tris[pick]
    return t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])


def patch_roughness(
    pieces: Sequence[trimesh.Trimesh],
    radii: Sequence[float],
    density: float = 40000.0,
    centres: int = 32,
    min_points: int = 20,
    seed: int = 0,
) -> tuple[list[float], int]:
    """Pooled RMS plane residual at each radius (object units) over the contact patches of
    ``pieces`` (each with ``face_attributes["neighbour"]``), and the number of patches used.

    ``density``: sample points per unit area; ``centres``: neighbourhoods per patch and radius;
    neighbourhoods with fewer than ``min_points`` points (patch edges, slivers) are skipped.
    """
    rng = np.random.default_rng(seed)
    sums, counts = np.zeros(len(radii)), np.zeros(len(radii))
    patches = 0
    for i, piece in enumerate(pieces):
        label = piece.face_attributes["neighbour"]
        for j in np.unique(label[label > i]):  # each shared surface once, from its lower piece
            faces = np.flatnonzero(label == j)
            area = float(piece.area_faces[faces].sum())
            count = int(density * area)
            if count < 4 * min_points:
                continue
            pts = _sample(piece, faces, count, rng)
            tree = cKDTree(pts)
            patches += 1
            for r, radius in enumerate(radii):
                for c in rng.choice(count, size=min(centres, count), replace=False):
                    near = pts[tree.query_ball_point(pts[c], radius)]
                    if len(near) < min_points:
                        continue
                    centred = near - near.mean(axis=0)
                    normal = np.linalg.svd(centred, full_matrices=False)[2][-1]
                    sums[r] += float(((centred @ normal) ** 2).sum())
                    counts[r] += len(near)
    return [float(np.sqrt(s / n)) if n else float("nan") for s, n in zip(sums, counts)], patches
