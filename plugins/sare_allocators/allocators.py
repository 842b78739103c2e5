"""Split the object-level query budget M over K fragments (sums to M exactly)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from sare.interfaces import Allocator


def _largest_remainder(weights: np.ndarray, total: int) -> np.ndarray:
    """Integer shares of ``total`` proportional to ``weights`` (Hamilton's method)."""
    if total <= 0:
        return np.zeros(len(weights), dtype=np.int64)
    share = weights / weights.sum() * total
    out = np.floor(share).astype(np.int64)
    rest = total - int(out.sum())
    order = np.argsort(-(share - out), kind="stable")
    out[order[:rest]] += 1
    return out


class AreaAllocator(Allocator):
    """M_i = min_per_part + share of the rest proportional to area (RPF/GARF: minimum 20)."""

    def __init__(self, min_per_part: int = 20):
        if min_per_part < 1:
            raise ValueError("min_per_part must be >= 1")
        self.min_per_part = min_per_part

    def allocate(self, areas: Sequence[float], budget: int) -> list[int]:
        a = np.asarray(areas, dtype=np.float64)
        if a.ndim != 1 or len(a) == 0 or not np.all(np.isfinite(a)) or np.any(a < 0):
            raise ValueError(f"areas must be K >= 1 finite non-negative numbers, got {list(areas)}")
        k = len(a)
        floor = min(self.min_per_part, budget // k)
        weights = a if a.sum() > 0 else np.ones(k)
        return (floor + _largest_remainder(weights, budget - floor * k)).tolist()


class UniformAllocator(Allocator):
    """M/K queries per fragment, the remainder to the largest fragments."""

    def allocate(self, areas: Sequence[float], budget: int) -> list[int]:
        k = len(areas)
        if k == 0:
            raise ValueError("cannot allocate queries to zero fragments")
        out = np.full(k, budget // k, dtype=np.int64)
        order = np.argsort(-np.asarray(areas, dtype=np.float64), kind="stable")
        out[order[: budget - int(out.sum())]] += 1
        return out.tolist()
