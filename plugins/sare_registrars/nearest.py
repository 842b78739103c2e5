"""Nearest-sample lookup by voxel grid, for scoring thousands of coarse poses at once.

A coarse search asks for the nearest target sample of ~10⁵-10⁶ moved points per fragment pair;
a KD-tree answers each in microseconds, a precomputed grid in one array lookup. scipy's
Euclidean feature transform (``ndimage.distance_transform_edt(return_indices=True)``) gives
every voxel its nearest occupied voxel, whose sample is the answer up to about one voxel.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

#: most voxels along one axis (bounds the grid's memory: 160³ int32 indices ≈ 16 MB)
MAX_CELLS = 160


class NearestGrid:
    """Approximately nearest of ``points`` for any query point, by lookup in a grid of edge
    ``voxel`` (coarsened to at most :data:`MAX_CELLS` per axis) over their bounding box grown by
    ``margin``. Queries outside the grid use its border voxel. Distances are exact to the sample found."""

    def __init__(self, points: np.ndarray, voxel: float, margin: float):
        self.points = np.asarray(points, float)
        self.low = self.points.min(0) - margin
        extent = self.points.max(0) + margin - self.low
        self.voxel = max(voxel, float(extent.max()) / (MAX_CELLS - 1), 1e-12)
        self.shape = np.floor(extent / self.voxel).astype(int) + 1
        owner = np.full(self.shape, -1, np.int32)
        owner[tuple(self._cells(self.points).T)] = np.arange(len(self.points), dtype=np.int32)
        feature = ndimage.distance_transform_edt(owner < 0, return_distances=False, return_indices=True)
        self.nearest = owner[tuple(feature)].ravel()  # flat, C order: one gather per query
        self.strides = np.array([self.shape[1] * self.shape[2], self.shape[2], 1])

    def _cells(self, x: np.ndarray) -> np.ndarray:
        cells = np.floor((x - self.low) / self.voxel).astype(int)
        return np.clip(cells, 0, self.shape - 1, out=cells)

    def query(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(distance (n,), index (n,)) of the sample found for each row of ``x`` (n, 3)."""
        idx = self.nearest[self._cells(x) @ self.strides]
        return np.linalg.norm(x - self.points[idx], axis=1), idx
