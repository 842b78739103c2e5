"""Whether a per-fragment confidence means what it says: the share of right poses among the
fragments of similar confidence (a reliability table). Each share carries a Wilson interval,
which stays inside [0, 1] and keeps its coverage at the handful of fragments one bin of a
held-out set holds, where the normal approximation gives [0, 0] for 0 of 3."""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

Z95 = 1.959963984540054  # the standard normal's 97.5 % quantile


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a proportion ``successes / n``; ``(nan, nan)`` for ``n == 0``."""
    if n == 0:
        return math.nan, math.nan
    if not 0 <= successes <= n:
        raise ValueError(f"{successes} successes out of {n}")
    p, z2 = successes / n, z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z / (1 + z2 / n) * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n))
    return max(0.0, centre - half), min(1.0, centre + half)


@dataclass(frozen=True)
class Bin:
    """One confidence bin ``[lo, hi)`` (the last one closed): its fragments, their mean
    confidence and the share of them placed right, with its Wilson interval."""

    lo: float
    hi: float
    n: int
    mean_confidence: float
    correct: int
    share: float
    share_lo: float
    share_hi: float


def reliability_bins(confidence: Iterable[float], correct: Iterable[bool], bins: int = 10) -> list[Bin]:
    """Equal-width bins over [0, 1] (a confidence of exactly 1 falls in the last); empty bins
    are kept, with ``n == 0`` and nan statistics, so every table has the same rows."""
    c, y = np.asarray(list(confidence), dtype=np.float64), np.asarray(list(correct), dtype=bool)
    if c.shape != y.shape:
        raise ValueError(f"{len(c)} confidences for {len(y)} outcomes")
    if c.size and (not np.all(np.isfinite(c)) or c.min() < 0 or c.max() > 1):
        raise ValueError("confidences must lie in [0, 1]")
    index = np.minimum((c * bins).astype(np.int64), bins - 1)
    out = []
    for b in range(bins):
        inside = index == b
        n, k = int(inside.sum()), int(y[inside].sum())
        lo, hi = wilson_interval(k, n)
        out.append(Bin(b / bins, (b + 1) / bins, n, float(c[inside].mean()) if n else math.nan, k,
                       k / n if n else math.nan, lo, hi))
    return out


def expected_calibration_error(bins: Iterable[Bin]) -> float:
    """Mean over fragments of ``|share right - mean confidence|`` of their bin (ECE); nan when empty."""
    full = [b for b in bins if b.n]
    total = sum(b.n for b in full)
    return sum(b.n * abs(b.share - b.mean_confidence) for b in full) / total if total else math.nan


@dataclass(frozen=True)
class FreeFragments:
    """Every free fragment (the anchor, fixed at confidence 1, left out) of a set of results."""

    confidence: np.ndarray  # the registrar's confidence; 0 for a fragment it did not place
    correct: np.ndarray  # the pose is right (the protocol's part accuracy)
    placed: np.ndarray  # the registrar placed it (else the flow's pose stands)


def free_fragments(rows: Iterable[Mapping[str, Any]]) -> FreeFragments:
    """The free fragments of evaluator result rows (``results.jsonl``): a fragment the registrar
    did not place scores 0, as it has no pose of the registrar's to be confident in."""
    conf, correct, placed = [], [], []
    for r in rows:
        reg = r.get("registration") or {"placed": [], "confidence": []}
        for i, ok in enumerate(r["part_correct"]):
            if i == r["anchor"]:
                continue
            is_placed = i in reg["placed"]
            conf.append(float(reg["confidence"][i]) if is_placed else 0.0)
            correct.append(bool(ok))
            placed.append(is_placed)
    return FreeFragments(np.asarray(conf, dtype=np.float64), np.asarray(correct, dtype=bool), np.asarray(placed, dtype=bool))
