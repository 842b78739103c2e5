"""Bootstrap intervals and the sweep report (synthetic sweeps, no training)."""

from __future__ import annotations

import math

import numpy as np

from sare.eval.intervals import bootstrap_ci


def test_bootstrap_interval_matches_the_normal_approximation():
    # 36 objects, 80 % solved: the mean's standard error is sqrt(p(1-p)/n) = 0.0667.
    values = [1.0] * 29 + [0.0] * 7
    low, high = bootstrap_ci(values)
    mean, se = np.mean(values), math.sqrt(np.mean(values) * (1 - np.mean(values)) / len(values))
    assert low < mean < high
    assert abs((high - low) - 2 * 1.96 * se) < 0.04
    assert bootstrap_ci(values) == (low, high)  # seeded


def test_bootstrap_interval_degenerate_inputs():
    assert bootstrap_ci([0.5]) == (0.5, 0.5)
    assert bootstrap_ci([0.3, 0.3, float("nan")]) == (0.3, 0.3)
    assert all(math.isnan(v) for v in bootstrap_ci([]))
