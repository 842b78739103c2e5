import numpy as np
import pytest
import trimesh
from sare_fracture.roughness import patch_roughness
from scipy.spatial import cKDTree

from sare.data.shapes import make_shape
from sare.errors import ConfigError, SareError
from sare.interfaces import Fracturer
from sare.plugins import load_plugins


def build(**params):
    return load_plugins().registry.build("fracturer", {"name": "voronoi", **params}, key="data.fracturer")


@pytest.fixture(scope="module")
def mug():
    return make_shape("mug", np.random.default_rng(0))


@pytest.fixture(scope="module")
def mug_pieces(mug):
    return build().fracture(mug, 5, seed=7)


def patch(piece, j):
    """Faces of ``piece`` on the fracture surface shared with piece j."""
    return piece.faces[piece.face_attributes["neighbour"] == j]


def plane_rms(points):
    centred = points - points.mean(axis=0)
    return float(np.linalg.svd(centred, compute_uv=False)[-1] / np.sqrt(len(points)))


def test_pieces_are_watertight_and_tile_the_object(mug, mug_pieces):
    assert isinstance(build(), Fracturer)
    assert len(mug_pieces) == 5
    assert all(p.is_watertight and p.volume > 0 for p in mug_pieces)
    total = sum(p.volume for p in mug_pieces)
    assert abs(total - mug.volume) <= 1e-6 * mug.volume
    assert sum(p.area for p in mug_pieces) > mug.area  # fracture surfaces were added
    assert all(len(p.split(only_watertight=False)) == 1 for p in mug_pieces)  # connected pieces


def test_outer_surface_is_the_original_surface(mug, mug_pieces):
    outer = sum(float(trimesh.triangles.area(p.vertices[patch(p, -1)]).sum()) for p in mug_pieces)
    assert outer == pytest.approx(mug.area, rel=1e-9)


def test_fracture_surfaces_mate(mug_pieces):
    checked = 0
    for i, a in enumerate(mug_pieces):
        for j in range(i + 1, len(mug_pieces)):
            fa, fb = patch(a, j), patch(mug_pieces[j], i)
            if len(fa) < 50:
                continue
            area_a = trimesh.triangles.area(a.vertices[fa]).sum()
            area_b = trimesh.triangles.area(mug_pieces[j].vertices[fb]).sum()
            assert area_a == pytest.approx(area_b, rel=1e-9)  # the same surface seen from both sides
            pa, pb = a.vertices[np.unique(fa)], mug_pieces[j].vertices[np.unique(fb)]
            assert np.median(cKDTree(pb).query(pa)[0]) < 1e-9  # they share the cut vertices
            checked += 1
    assert checked >= 2


def test_fracture_surfaces_are_not_planar():
    blob = make_shape("blob", np.random.default_rng(0))
    pieces = build().fracture(blob, 5, seed=3)
    rms = [
        plane_rms(p.vertices[np.unique(patch(p, j))])
        for i, p in enumerate(pieces)
        for j in range(len(pieces))
        if j > i and len(patch(p, j)) >= 100
    ]
    assert len(rms) >= 3
    assert np.median(rms) > 5e-3  # vertex sampling noise is 0: a planar cut gives < 1e-9 (next test)


@pytest.fixture(scope="module")
def blob():
    return make_shape("blob", np.random.default_rng(0))


@pytest.fixture(scope="module")
def rough_pieces(blob):
    return load_plugins().registry.build("fracturer", {"name": "rough"}, key="f").fracture(blob, 4, seed=3)


def test_rough_pieces_are_watertight_connected_and_tile_the_object(blob, rough_pieces):
    assert len(rough_pieces) == 4
    assert all(p.is_watertight and p.volume > 0 and len(p.split(only_watertight=False)) == 1 for p in rough_pieces)
    assert sum(p.volume for p in rough_pieces) == pytest.approx(blob.volume, rel=1e-6)
    outer = sum(float(trimesh.triangles.area(p.vertices[patch(p, -1)]).sum()) for p in rough_pieces)
    assert outer == pytest.approx(blob.area, rel=1e-9)


def test_rough_fracture_surfaces_mate_exactly(rough_pieces):
    checked = 0
    for i, a in enumerate(rough_pieces):
        for j in range(i + 1, len(rough_pieces)):
            fa, fb = patch(a, j), patch(rough_pieces[j], i)
            if len(fa) == 0:
                assert len(fb) == 0
                continue
            area_a = trimesh.triangles.area(a.vertices[fa]).sum()
            assert area_a == pytest.approx(trimesh.triangles.area(rough_pieces[j].vertices[fb]).sum(), rel=1e-9)
            pa, pb = a.vertices[np.unique(fa)], rough_pieces[j].vertices[np.unique(fb)]
            assert np.median(cKDTree(pb).query(pa)[0]) < 1e-9
            checked += 1
    assert checked >= 3


def test_rough_surfaces_are_rougher_at_small_scale_than_smooth_bends(blob, rough_pieces):
    smooth = build().fracture(blob, 4, seed=3)
    planar = load_plugins().registry.build("fracturer", {"name": "planar"}, key="f").fracture(blob, 4, seed=3)
    (r_small, r_large), n = patch_roughness(rough_pieces, [0.02, 0.1])
    (s_small, s_large), _ = patch_roughness(smooth, [0.02, 0.1])
    (p_small, p_large), _ = patch_roughness(planar, [0.02, 0.1])
    assert n >= 3 and max(p_small, p_large) < 1e-12  # the statistic is 0 on planes
    assert s_small < s_large and r_small < r_large  # residuals grow with the neighbourhood
    assert r_small > 5 * s_small  # facets and ridges at 1/50 of the object: a bend is flat there


def test_roughness_of_a_known_corrugation():
    """A triangle-wave roof of slope 1 and period P: points within r << P of a ridge deviate
    from their plane; far from ridges (a flat facet) by 0. At r >> P the RMS is amplitude/sqrt(3)."""
    x, y = np.meshgrid(np.linspace(0, 1, 201), np.linspace(0, 1, 201))
    amp = 0.01
    z = amp * (2 / np.pi) * np.arcsin(np.sin(2 * np.pi * x / 0.04))  # period 0.04, amplitude 0.01
    grid = trimesh.Trimesh(np.column_stack([x.ravel(), y.ravel(), z.ravel()]), _grid_faces(201), process=False)
    grid.face_attributes["neighbour"] = np.ones(len(grid.faces), dtype=np.int64)
    other = grid.copy()
    other.face_attributes["neighbour"] = np.zeros(len(grid.faces), dtype=np.int64)
    (large,), n = patch_roughness([grid, other], [0.2], density=20000, centres=16)
    assert n == 1
    assert large == pytest.approx(amp / np.sqrt(3), rel=0.1)


def _grid_faces(n):
    i = np.arange(n - 1)
    a = (i[:, None] * n + i[None, :]).ravel()
    return np.vstack([np.column_stack([a, a + 1, a + n]), np.column_stack([a + 1, a + n + 1, a + n])])


def test_planar_fracturer_gives_flat_cuts(mug):
    pieces = load_plugins().registry.build("fracturer", {"name": "planar"}, key="f").fracture(mug, 4, seed=1)
    assert abs(sum(p.volume for p in pieces) - mug.volume) <= 1e-6 * mug.volume
    rms = [plane_rms(p.vertices[np.unique(patch(p, j))]) for p in pieces for j in range(4) if len(patch(p, j)) >= 3]
    assert rms and max(rms) < 1e-9


def test_deterministic_under_a_seed(mug):
    fracturer = build()
    a, b = fracturer.fracture(mug, 3, seed=11), fracturer.fracture(mug, 3, seed=11)
    for p, q in zip(a, b, strict=False):
        np.testing.assert_array_equal(p.vertices, q.vertices)
        np.testing.assert_array_equal(p.faces, q.faces)
    c = fracturer.fracture(mug, 3, seed=12)
    assert not np.array_equal(a[0].vertices, c[0].vertices)


def test_volume_constraint_holds_and_rejects():
    box = trimesh.creation.box((1.0, 0.8, 0.6))  # any watertight user mesh is accepted
    pieces = build(min_volume_ratio=0.5).fracture(box, 4, seed=0)
    assert min(p.volume for p in pieces) >= 0.5 * box.volume / 4
    with pytest.raises(SareError, match="volume constraint") as err:
        build(min_volume_ratio=0.999, max_tries=3).fracture(box, 6, seed=0)
    assert "\n" not in str(err.value)


@pytest.mark.parametrize(
    "case, pieces, message",
    [
        ("open", 3, "not watertight"),
        ("nan", 3, "NaN"),
        ("ok", 1, "num_pieces must be an integer >= 2"),
        ("ok", 65, "exceeds max_pieces=64"),
    ],
)
def test_bad_input_is_one_line(case, pieces, message):
    mesh = trimesh.creation.icosphere(subdivisions=1)
    if case == "open":
        mesh = trimesh.Trimesh(mesh.vertices, mesh.faces[1:], process=False)
    elif case == "nan":
        mesh.vertices[0, 0] = np.nan
    with pytest.raises(SareError, match=message) as err:
        build().fracture(mesh, pieces, seed=0)
    assert "\n" not in str(err.value)


def test_too_rough_warp_is_a_config_error():
    with pytest.raises(ConfigError, match="could fold space"):
        build(roughness=0.3, frequency=3.0)
    with pytest.raises(ConfigError, match="could fold space"):
        load_plugins().registry.build("fracturer", {"name": "rough", "bend": 0.2}, key="f")
