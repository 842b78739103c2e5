"""Rotation-invariant local descriptors of oriented surface samples.

At each of a few neighbourhood sizes (k nearest samples) a sample gets: the shape of its
neighbourhood (the two smallest covariance eigenvalues' shares: flat, edge-like or curved), how
its neighbours' normals agree with its own (mean, minimum, share turned more than 120 degrees away: the far side of
a thin wall), how far they lie off its tangent plane (signed and unsigned, relative to the
neighbourhood radius: convex or concave), the angle between its normal and the neighbourhood's
best-fit plane, and the neighbourhood radius itself (log); plus where it lies on the fragment
(distance from the centroid relative to the mean, and whether its normal faces outwards).
Every quantity is a dot product or a distance, so a rigid motion of the fragment leaves it
unchanged. Thin fracture strips (the rims of broken shells) differ from the walls beside them
in exactly these: their normals turn 90 degrees from the walls within a wall's thickness.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.spatial import cKDTree

#: neighbourhood sizes (nearest samples), finest first
SCALES: tuple[int, ...] = (10, 30, 80)
#: descriptors per scale, and those of the whole fragment
PER_SCALE, GLOBAL = 9, 2


def descriptor_dim(scales: Sequence[int] = SCALES) -> int:
    return PER_SCALE * len(scales) + GLOBAL


def describe(points: np.ndarray, normals: np.ndarray, scales: Sequence[int] = SCALES) -> np.ndarray:
    """(n, descriptor_dim(scales)) float32 descriptors of ``points`` (n, 3) with unit ``normals``."""
    n = len(points)
    tree = cKDTree(points)
    out: list[np.ndarray] = []
    for scale in scales:
        k = max(2, min(scale, n))
        dist, idx = tree.query(points, k=k)
        near, near_normals = points[idx], normals[idx]
        centred = near - near.mean(1, keepdims=True)
        values, vectors = np.linalg.eigh(np.einsum("nki,nkj->nij", centred, centred) / k)
        values = np.maximum(values, 1e-12)
        share = values / values.sum(1, keepdims=True)
        agree = np.einsum("nkj,nj->nk", near_normals, normals)
        radius = np.maximum(dist[:, -1], 1e-9)
        offset = np.einsum("nkj,nj->nk", near - points[:, None], normals) / radius[:, None]
        tilt = np.abs(np.einsum("nj,nj->n", vectors[:, :, 0], normals))
        out += [share[:, 0], share[:, 1], agree.mean(1), agree.min(1), (agree < -0.5).mean(1), offset.mean(1), np.abs(offset).mean(1),
                tilt, np.log(radius)]
    centred = points - points.mean(0)
    reach = np.linalg.norm(centred, axis=1)
    out += [reach / max(reach.mean(), 1e-12), np.einsum("nj,nj->n", centred / np.maximum(reach[:, None], 1e-12), normals)]
    return np.stack(out, 1).astype(np.float32)
