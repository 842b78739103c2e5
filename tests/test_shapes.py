import numpy as np
import pytest

from sare.data.shapes import ALL_FAMILIES, FAMILIES, ShapeSpace, category, make_shape
from sare.errors import SareError


@pytest.mark.parametrize("family", ALL_FAMILIES)
def test_every_family_is_a_watertight_unit_box_object(family):
    mesh = make_shape(family, np.random.default_rng(3))
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.volume > 0
    lo, hi = mesh.bounds
    assert np.max(hi - lo) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose((lo + hi) / 2, 0.0, atol=1e-12)
    assert len(mesh.faces) <= 5000
    assert len(mesh.split(only_watertight=False)) == 1  # one connected solid (the mug's handle is unioned)


def test_at_least_sixteen_families_with_camelcase_categories():
    assert len(ALL_FAMILIES) >= 16 and FAMILIES == ALL_FAMILIES[:8]  # the classic eight stay the default
    assert category("wineglass") == "WineGlass" and category("figure") == "ToyFigure"
    assert all(category(f)[0].isupper() for f in ALL_FAMILIES)


@pytest.mark.parametrize("family, kind", [("rock", "organic"), ("branch", "elongated"), ("bone", "elongated"), ("pipe", "elongated"),
                                          ("cookie", "flat"), ("tile", "flat"), ("shell", "shell")])
def test_new_families_have_their_kind_of_proportions(family, kind):
    mesh = make_shape(family, np.random.default_rng(1))
    extents = np.sort(mesh.extents)
    if kind == "elongated":
        assert extents[1] < 0.7  # one long axis
    elif kind == "flat":
        assert extents[0] < 0.2 and extents[1] > 0.5  # one thin axis
    elif kind == "shell":
        assert mesh.volume < 0.2 * mesh.convex_hull.volume  # hollow
    else:
        assert mesh.volume > 0.5 * mesh.convex_hull.volume  # a lump, not a revolved vessel
        hull = np.linalg.eigvalsh(np.cov(mesh.vertices.T))
        assert hull.max() / hull.min() > 1.2  # squashed along random axes, not a sphere


def test_default_space_draws_the_classic_shapes_unchanged():
    space = ShapeSpace()
    for i in range(len(FAMILIES)):
        a, b = space.draw(i, np.random.default_rng([0, i])), make_shape(FAMILIES[i], np.random.default_rng([0, i]))
        np.testing.assert_array_equal(a.vertices, b.vertices)


def test_stretch_and_random_up_change_proportions_and_orientation():
    plain = ShapeSpace(families=("bottle",))
    turned = ShapeSpace(families=("bottle",), stretch=0.5, random_up=True)
    a, b = plain.draw(0, np.random.default_rng(2)), turned.draw(0, np.random.default_rng(2))
    assert b.is_watertight and np.max(b.extents) == pytest.approx(1.0)
    # the bottle's long axis is z; turned, it points elsewhere
    long_axis = np.linalg.eigh(np.cov(b.vertices.T))[1][:, -1]
    assert abs(long_axis[2]) < 0.99 and np.argmax(a.extents) == 2
    ratios = [np.sort(turned.draw(0, np.random.default_rng(s)).extents)[1] for s in range(6)]
    assert np.ptp(ratios) > 0.05  # proportions vary between draws


def test_shape_space_nodes():
    assert ShapeSpace.from_node({"families": "all"}).families == ALL_FAMILIES
    assert ShapeSpace.from_node(None) == ShapeSpace()
    assert ShapeSpace.from_node({"families": "rock,tile", "stretch": 0.2}).families == ("rock", "tile")
    with pytest.raises(SareError, match="Did you mean 'rock'"):
        ShapeSpace.from_node({"families": ["rokc"]})
    with pytest.raises(SareError, match="unknown key"):
        ShapeSpace.from_node({"famlies": "all"})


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


def test_generate_draws_from_the_chosen_families_with_stretch_and_random_up(tmp_path):
    import json

    from sare.cli.main import main

    out = tmp_path / "data"
    args = ["data", "generate", "--out", str(out), "--objects", "2", "--pieces", "2", "--families", "rock,tile", "--quiet"]
    assert main([*args, "--stretch", "0.3", "--random-up"]) == 0
    names = sorted((out / "data_split/everyday.train.txt").read_text().split() + (out / "data_split/everyday.val.txt").read_text().split())
    assert names == ["everyday/Rock/rock_000", "everyday/Tile/tile_001"]
    meta = json.loads((out / "meta.json").read_text())
    assert meta["families"] == ["rock", "tile"] and meta["stretch"] == 0.3 and meta["random_up"] is True
    assert main(args) == 2  # the same root without stretch and random up: other settings, refused
