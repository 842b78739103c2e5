"""Compiled inner loops of the registrar (numba): the coarse pose search and the winding number.

The coarse search scores ~10³ rotations per patch pair, each by a few translation-only ICP steps
over ~10² subsampled points against a :class:`~sare_registrars.nearest.NearestGrid`. In numpy
every step materialises (H, m, 3) temporaries and a per-row argsort; here one pass per
hypothesis keeps them in registers and cache. The inside test's winding number sums ~10³
dipoles at each of ~10² points for every judged pose; the fused loop needs no (n, m) matrices
(measured: 3x and 6x the numpy versions; ``benchmarks/bench_registrar.py`` for the registrar).
numba rather than a C extension: a pip wheel, no compiler on the user's machine, and the loop
stays readable Python. Imported on first use, so ``import sare_registrars`` stays cheap.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def coarse_search(
    rots: np.ndarray, trans: np.ndarray, src: np.ndarray, src_n: np.ndarray, points: np.ndarray, normals: np.ndarray,
    nearest: np.ndarray, low: np.ndarray, voxel: float, shape: np.ndarray, strides: np.ndarray, cap: float, opposed: float, shifts: int,
    keep: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Per hypothesis h (rotation ``rots[h]``, start ``trans[h]``): ``shifts`` translation steps,
    each by the mean offset of the ``keep`` closest of ``src`` to their nearest grid sample, then
    the mean of the ``keep`` smallest distances, where a sample whose normal does not oppose its
    nearest sample's (cosine ≥ ``opposed``) counts as ``cap``. Returns (costs (H,), translations
    (H, 3)); the same quantities as :func:`sare_registrars.pairwise.coarse_costs` documents."""
    count, m = rots.shape[0], src.shape[0]
    costs = np.empty(count)
    out = trans.copy()
    moved = np.empty((m, 3))
    turned = np.empty((m, 3))
    turned_n = np.empty((m, 3))
    dist = np.empty(m)
    found = np.empty(m, np.int64)
    for h in range(count):
        r = rots[h]
        for i in range(m):
            for a in range(3):
                turned[i, a] = r[a, 0] * src[i, 0] + r[a, 1] * src[i, 1] + r[a, 2] * src[i, 2]
                turned_n[i, a] = r[a, 0] * src_n[i, 0] + r[a, 1] * src_n[i, 1] + r[a, 2] * src_n[i, 2]
        for step in range(shifts + 1):
            for i in range(m):
                flat = 0
                for a in range(3):
                    x = turned[i, a] + out[h, a]
                    moved[i, a] = x
                    cell = int(np.floor((x - low[a]) / voxel))
                    cell = min(max(cell, 0), shape[a] - 1)
                    flat += cell * strides[a]
                j = nearest[flat]
                found[i] = j
                d2, opp = 0.0, 0.0
                for a in range(3):
                    diff = moved[i, a] - points[j, a]
                    d2 += diff * diff
                    opp += turned_n[i, a] * normals[j, a]
                dist[i] = min(np.sqrt(d2), cap) if opp < opposed else cap
            if step == shifts:
                break
            order = np.argsort(dist, kind="mergesort")[:keep]
            for a in range(3):
                shift = 0.0
                for i in order:
                    shift += points[found[i], a] - moved[i, a]
                out[h, a] += shift / keep
        costs[h] = np.sort(dist)[:keep].mean()
    return costs, out


@njit(cache=True, nogil=True)
def winding_numbers(query: np.ndarray, src: np.ndarray, moment: np.ndarray) -> np.ndarray:
    """Generalised winding number at each row of ``query`` of the dipoles at ``src`` with
    area-weighted normals ``moment``: the sum of (s - q) · m / (4π |s - q|³), one pass with no
    (n, m) temporaries."""
    out = np.empty(query.shape[0])
    for i in range(query.shape[0]):
        total = 0.0
        for j in range(src.shape[0]):
            dx, dy, dz = src[j, 0] - query[i, 0], src[j, 1] - query[i, 1], src[j, 2] - query[i, 2]
            d2 = max(dx * dx + dy * dy + dz * dz, 1e-12)
            total += (dx * moment[j, 0] + dy * moment[j, 1] + dz * moment[j, 2]) / (d2 * np.sqrt(d2))
        out[i] = total / (4 * np.pi)
    return out
