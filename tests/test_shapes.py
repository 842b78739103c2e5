import numpy as np
import pytest

from sare.data.shapes import FAMILIES, category, make_shape
from sare.errors import SareError


@pytest.mark.parametrize("family", FAMILIES)
def test_every_family_is_a_watertight_unit_box_object(family):
    mesh = make_shape(family, np.random.default_rng(3))
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.volume > 0
    lo, hi = mesh.bounds
    assert np.max(hi - lo) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose((lo + hi) / 2, 0.0, atol=1e-12)
    assert len(mesh.faces) <= 5000
    assert len(mesh.split(only_watertight=False)) == 1  # one connected solid (the mug's handle is unioned)


def test_at_least_six_families_with_camelcase_categories():
    assert len(FAMILIES) >= 6
    assert category("wineglass") == "WineGlass" and category("vase") == "Vase"


def test_proportions_are_random_but_reproducible():
    a = make_shape("vase", np.random.default_rng(0))
    b = make_shape("vase", np.random.default_rng(0))
    c = make_shape("vase", np.random.default_rng(1))
    np.testing.assert_array_equal(a.vertices, b.vertices)
    assert a.volume != pytest.approx(c.volume, rel=1e-3)


def test_thin_shells_are_hollow():
    bowl = make_shape("bowl", np.random.default_rng(0))
    lo, hi = bowl.bounds
    assert bowl.volume < 0.2 * np.prod(hi - lo)  # a solid of revolution filling its box would be ~0.6


def test_unknown_family_is_one_line_with_a_suggestion():
    with pytest.raises(SareError, match="Did you mean 'bowl'") as err:
        make_shape("bowll", np.random.default_rng(0))
    assert "\n" not in str(err.value)
