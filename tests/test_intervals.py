"""Cluster bootstrap over objects: fractures of one object are resampled together."""

from __future__ import annotations

import numpy as np
import pytest

from sare.eval.intervals import bootstrap_ci, object_of
from sare.eval.metrics import aggregate


def test_object_of_strips_the_fracture_folder():
    assert object_of("everyday/Bowl/bowl_3/fractured_12") == "everyday/Bowl/bowl_3"
    assert object_of("modelnet/plant/11812/fracture_0") == "modelnet/plant/11812"
    assert object_of("my_pieces") == "my_pieces"


def test_cluster_interval_matches_the_normal_approximation_over_objects():
    """40 objects, 3 fractures each with the object's value: the fractures carry no more
    information than the objects, so the interval is the objects' normal-approximation interval
    (mean ± 1.96 s/√40), and clearly wider than resampling the 120 fractures as independent."""
    rng = np.random.default_rng(0)
    per_object = rng.uniform(0, 1, 40)
    values = np.repeat(per_object, 3)
    groups = [f"obj{i}" for i in range(40) for _ in range(3)]
    low, high = bootstrap_ci(values, groups=groups, n_boot=20000)
    half = 1.96 * per_object.std(ddof=1) / np.sqrt(40)
    assert low == pytest.approx(per_object.mean() - half, abs=0.012)
    assert high == pytest.approx(per_object.mean() + half, abs=0.012)
    iid_low, iid_high = bootstrap_ci(values, n_boot=20000)
    assert (high - low) > 1.5 * (iid_high - iid_low)  # √3 in expectation


def test_cluster_interval_weights_objects_by_their_fracture_count():
    """The resampled statistic is the mean over fractures, so a one-fracture object weighs less
    than a three-fracture one; with every object alike the interval collapses to the value."""
    assert bootstrap_ci([1.0, 1.0, 1.0, 1.0], groups=["a", "a", "a", "b"]) == (1.0, 1.0)
    low, high = bootstrap_ci([1.0, 1.0, 1.0, 0.0], groups=["a", "a", "a", "b"], n_boot=5000)
    # resamples: {a,a} -> 1, {b,b} -> 0, {a,b} -> 3/4 (not 1/2): the quantiles sit on those values
    assert low == 0.0 and high == 1.0
    mid = bootstrap_ci([1.0, 1.0, 1.0, 0.0], groups=["a", "a", "a", "b"], n_boot=5000, level=0.4)
    assert mid == (0.75, 0.75)
    with pytest.raises(ValueError, match="groups"):
        bootstrap_ci([1.0, 0.0], groups=["a"])


def test_aggregate_resamples_objects_of_named_rows():
    rows = [{"protocol": "garf", "K": 2, "name": f"e/C/o{i}/fractured_{j}", "PA": float(i % 2), "CD": 0.0,
             "RMSE_R": 0.0, "RMSE_T": 0.0} for i in range(10) for j in range(3)]
    g = aggregate(rows)["groups"]["all"]
    assert g["n"] == 30 and g["PA"] == pytest.approx(0.5)
    assert (g["PA_lo"], g["PA_hi"]) == bootstrap_ci([r["PA"] for r in rows], groups=[object_of(r["name"]) for r in rows])
    assert (g["PA_lo"], g["PA_hi"]) != bootstrap_ci([r["PA"] for r in rows])
