"""Bootstrap confidence intervals over objects.

A test split of a few dozen objects cannot separate 80.8 % from 78.1 % PA; every PA in a results
table therefore carries a percentile-bootstrap interval of the mean over per-object values.
Held-out sets hold several fractures of each object, which are not independent draws: with
``groups`` the bootstrap resamples whole objects (a cluster bootstrap) and takes the mean over
all their fractures. Without groups the resampling is :func:`scipy.stats.bootstrap`.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Sequence

import numpy as np
from scipy.stats import bootstrap

_FRACTURE = re.compile(r"[/\\]fractured?_\d+$")


def object_of(name: str) -> str:
    """The object a fracture belongs to: ``everyday/Bowl/bowl_3/fractured_1`` -> ``everyday/Bowl/bowl_3``
    (Breaking Bad's layout); any other name is its own object."""
    return _FRACTURE.sub("", name)


def bootstrap_ci(
    values: Iterable[float],
    n_boot: int = 2000,
    seed: int = 0,
    level: float = 0.95,
    groups: Sequence[str] | None = None,
) -> tuple[float, float]:
    """Percentile-bootstrap ``level`` interval of the mean of per-fracture ``values``.

    ``groups[i]`` names the object value i belongs to: whole objects are resampled (module
    docstring). Non-finite values are dropped. Returns ``(nan, nan)`` for no values and ``(v, v)``
    when all values are equal (a single object included). Deterministic for a given ``seed``.
    """
    x = np.asarray([float(v) for v in values], dtype=np.float64)
    keep = np.isfinite(x)
    x = x[keep]
    if x.size == 0:
        return math.nan, math.nan
    if np.all(x == x[0]):
        return float(x[0]), float(x[0])
    if groups is not None:
        if len(groups) != len(keep):
            raise ValueError(f"{len(groups)} groups for {len(keep)} values")
        return _cluster_ci(x, np.asarray(groups, dtype=object)[keep], n_boot, seed, level)
    res = bootstrap(
        (x,),
        np.mean,
        n_resamples=n_boot,
        confidence_level=level,
        method="percentile",
        rng=np.random.default_rng(seed),
    )
    return float(res.confidence_interval.low), float(res.confidence_interval.high)


def _cluster_ci(x: np.ndarray, groups: np.ndarray, n_boot: int, seed: int, level: float) -> tuple[float, float]:
    """Resample clusters with replacement; each resample's statistic is the mean over all the
    values of the drawn clusters (sum of their sums over the sum of their counts)."""
    _, index = np.unique(groups, return_inverse=True)
    sums = np.bincount(index, weights=x)
    counts = np.bincount(index).astype(np.float64)
    draws = np.random.default_rng(seed).integers(0, len(sums), size=(n_boot, len(sums)))
    means = sums[draws].sum(1) / counts[draws].sum(1)
    alpha = (1 - level) / 2
    low, high = np.quantile(means, [alpha, 1 - alpha])
    return float(low), float(high)
