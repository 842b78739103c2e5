"""The fracture label's distance follows RPF's rule with its N = 5000 points per object, measured
against each fragment's surface at RPF's density at least, so whether a point is labelled
fracture does not depend on how many queries the model samples."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from sare.data import preprocess
from sare.data.preprocess import RPF_POINTS, sample_object
from sare.testing.fixtures import fractured


def _area_uniform_rate(fs, allocator, budget: int, monkeypatch) -> float:
    """Share of fracture-labelled points among area-uniform surface samples (every dense sample
    made a query), at the dense-sample budget of ``budget`` queries. FPS query selection is
    replaced for this: at small budgets it favours thin rims, whatever the label rule."""
    monkeypatch.setattr(preprocess, "farthest_point_sampling", lambda pts, count, start=0: np.arange(len(pts)))
    obj = sample_object(fs, allocator, budget, np.random.default_rng(0), dense_per_query=4)
    return float(np.concatenate(obj.frac_label).mean())


@pytest.mark.parametrize("family,pieces", [("box", 3), ("bowl", 4), ("mug", 4), ("blob", 5)])
def test_positive_rate_does_not_depend_on_the_query_budget(registry, family, pieces, monkeypatch):
    fs = fractured(registry, family, pieces, seed=1, fracturer="voronoi")
    allocator = registry.build("allocator", {"name": "area", "min_per_part": 8}, key="test")
    small, large = (_area_uniform_rate(fs, allocator, m, monkeypatch) for m in (128, 1024))
    assert abs(small - large) <= 0.1 * large, (family, small, large)


def test_tau_is_rpfs_formula_with_5000_points(registry):
    fs = fractured(registry, "box", 3, seed=0)
    allocator = registry.build("allocator", {"name": "area", "min_per_part": 8}, key="test")
    taus = {m: sample_object(fs, allocator, m, np.random.default_rng(0)).tau for m in (128, 1024)}
    area = sum(trimesh.Trimesh(f.vertices, f.faces, process=False).area for f in fs.fragments)
    assert taus[128] == taus[1024] == pytest.approx(np.sqrt(2 * area / RPF_POINTS + 1e-4), rel=1e-9)
