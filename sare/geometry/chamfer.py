"""Chamfer distance, Breaking Bad / GARF / RPF convention: squared L2, both directions summed.

``CD(A, B) = mean_{x in A} min_{y in B} ||x - y||^2 + mean_{y in B} min_{x in A} ||x - y||^2``
(pytorch3d ``chamfer_distance(..., point_reduction="mean")``).
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.spatial import cKDTree
from torch import Tensor


def nearest_sq(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Squared distance from every point of ``src`` (n, 3) to its nearest neighbour in ``dst`` (m, 3)."""
    d, _ = cKDTree(np.asarray(dst, dtype=np.float64)).query(np.asarray(src, dtype=np.float64), k=1)
    return d**2


def chamfer(a: np.ndarray, b: np.ndarray) -> float:
    """Chamfer distance between point sets ``a`` (n, 3) and ``b`` (m, 3), both non-empty."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if len(a) == 0 or len(b) == 0:
        raise ValueError("chamfer of an empty point set is undefined")
    return float(nearest_sq(a, b).mean() + nearest_sq(b, a).mean())


def chamfer_torch(a: Tensor, b: Tensor) -> Tensor:
    """Batched, differentiable Chamfer distance: ``a`` (B, n, 3), ``b`` (B, m, 3) -> (B,).

    Dense ``cdist``: memory is B·n·m, so keep n, m to a few thousand points.
    """
    d = torch.cdist(a, b).square()
    return d.min(dim=2).values.mean(dim=1) + d.min(dim=1).values.mean(dim=1)
