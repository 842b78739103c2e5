"""Sparse voxel sets as sorted unique int64 keys (numpy), for geometric verification.

A voxel ``(i, j, k)`` covers ``[i, i+1) x [j, j+1) x [k, k+1)`` times ``voxel_size``; keys pack the
three indices into one int64 (21 bits each), so set operations are ``np.intersect1d`` / ``union1d``.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

_BITS = 21
_BIAS = 1 << (_BITS - 1)
_MASK = (1 << _BITS) - 1
#: largest dense grid :func:`interior` evaluates (cells)
MAX_GRID_CELLS = 4_000_000


def pack(ijk: np.ndarray) -> np.ndarray:
    """(n, 3) integer voxel indices in [-2^20, 2^20) -> (n,) int64 keys."""
    ijk = np.asarray(ijk, dtype=np.int64) + _BIAS
    if ijk.size and (ijk.min() < 0 or ijk.max() > _MASK):
        raise ValueError("voxel index out of range: coordinates too large for this voxel size")
    return (ijk[:, 0] << (2 * _BITS)) | (ijk[:, 1] << _BITS) | ijk[:, 2]


def unpack(keys: np.ndarray) -> np.ndarray:
    keys = np.asarray(keys, dtype=np.int64)
    return np.stack([(keys >> (2 * _BITS)) & _MASK, (keys >> _BITS) & _MASK, keys & _MASK], -1) - _BIAS


def voxel_index(points: np.ndarray, voxel_size: float) -> np.ndarray:
    return np.floor(np.asarray(points, dtype=np.float64) / voxel_size).astype(np.int64)


def occupied(points: np.ndarray, voxel_size: float) -> np.ndarray:
    """Keys of the voxels containing at least one point."""
    if len(points) == 0:
        return np.empty(0, dtype=np.int64)
    return np.unique(pack(voxel_index(points, voxel_size)))


def dilate(keys: np.ndarray, radius: int) -> np.ndarray:
    """Grow a voxel set by ``radius`` voxels in the Chebyshev (26-neighbour) sense."""
    if radius <= 0 or len(keys) == 0:
        return keys
    r = np.arange(-radius, radius + 1)
    offsets = np.stack(np.meshgrid(r, r, r, indexing="ij"), -1).reshape(-1, 3)
    ijk = unpack(keys)[:, None, :] + offsets[None]
    return np.unique(pack(ijk.reshape(-1, 3)))


def count_common(a: np.ndarray, b: np.ndarray) -> int:
    return int(np.intersect1d(a, b, assume_unique=True).size)


def interior(points: np.ndarray, normals: np.ndarray, voxel_size: float, k: int = 4) -> np.ndarray:
    """Keys of voxels whose centres lie inside the closed surface sampled by ``points``.

    ``normals`` must point outwards. A centre ``c`` is inside when the mean signed plane distance
    ``(c - q)·n_q`` to its ``k`` nearest samples is negative. Only the samples' bounding box is
    scanned; thin walls narrower than a voxel contain no centre and so add nothing.
    """
    if len(points) == 0:
        return np.empty(0, dtype=np.int64)
    lo = voxel_index(points.min(0), voxel_size)
    hi = voxel_index(points.max(0), voxel_size)
    shape = hi - lo + 1
    if int(np.prod(shape)) > MAX_GRID_CELLS:
        raise ValueError(f"interior grid of {shape.tolist()} cells is too large; use a larger voxel size")
    axes = [np.arange(a, b + 1) for a, b in zip(lo, hi, strict=True)]
    ijk = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    centres = (ijk + 0.5) * voxel_size
    k = min(k, len(points))
    _, nn = cKDTree(points).query(centres, k=k)
    nn = nn.reshape(len(centres), k)
    signed = np.einsum("nkd,nkd->nk", centres[:, None, :] - points[nn], normals[nn]).mean(1)
    return np.unique(pack(ijk[signed < 0]))
