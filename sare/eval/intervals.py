"""Bootstrap confidence intervals over objects.

A test split of a few dozen objects cannot separate 80.8 % from 78.1 % PA; every PA in a results
table therefore carries a percentile-bootstrap interval of the mean over per-object values.
The resampling is :func:`scipy.stats.bootstrap` (a well-tested implementation, vectorised).
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np
from scipy.stats import bootstrap


def bootstrap_ci(
    values: Iterable[float], n_boot: int = 2000, seed: int = 0, level: float = 0.95
) -> tuple[float, float]:
    """Percentile-bootstrap ``level`` interval of the mean of per-object ``values``.

    Non-finite values are dropped. Returns ``(nan, nan)`` for no values and ``(v, v)`` when all
    values are equal (a single object included). Deterministic for a given ``seed``.
    """
    x = np.asarray([float(v) for v in values], dtype=np.float64)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return math.nan, math.nan
    if np.all(x == x[0]):
        return float(x[0]), float(x[0])
    res = bootstrap(
        (x,),
        np.mean,
        n_resamples=n_boot,
        confidence_level=level,
        method="percentile",
        rng=np.random.default_rng(seed),
    )
    return float(res.confidence_interval.low), float(res.confidence_interval.high)
