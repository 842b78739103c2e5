"""The registrar's geometric kernels against their definitions: the winding-number inside test,
contact within a tolerance, the mating ICP's bounded correspondences, the compiled coarse search
against its numpy statement, the coarse rotations, and the fracture band kept where the crease
split loses it."""

from __future__ import annotations

import numpy as np
import pytest
from sare_registrars.nearest import NearestGrid
from sare_registrars.pairwise import (
    OPPOSED,
    PreparedFragment,
    coarse_costs,
    coarse_rotations,
    contact,
    inside,
    mating_icp,
)
from scipy.spatial.transform import Rotation

from sare.errors import ConfigError


def _sphere(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Unit-sphere samples with outward normals (Fibonacci lattice, turned by a random rotation)."""
    i = np.arange(n) + 0.5
    phi, theta = np.arccos(1 - 2 * i / n), np.pi * (1 + 5**0.5) * i
    points = np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], 1)
    points = Rotation.random(random_state=seed).apply(points)
    return points, points.copy()


def _fragment(points: np.ndarray, normals: np.ndarray, fracture: np.ndarray) -> PreparedFragment:
    return PreparedFragment.build(points, normals, fracture.astype(float), 0.5, 35.0, 0.03, mask=fracture)


def test_inside_is_the_solid_away_from_its_surface_and_false_outside_the_bounding_box():
    points, normals = _sphere(3000)
    frag = _fragment(points, normals, np.zeros(len(points), bool))
    rng = np.random.default_rng(1)
    query = rng.uniform(-2.0, 2.0, (4000, 3))  # most outside the box, many in its corners outside the sphere
    radius = np.linalg.norm(query, axis=1)
    margin = 0.05
    got = inside(query, frag, margin)
    clear = np.abs(radius - 1.0) > 2 * margin  # away from the surface the answer is the solid's
    np.testing.assert_array_equal(got[clear], radius[clear] < 1.0)
    assert not got[np.abs(radius - 1.0) < 0.5 * margin].any()  # within the margin: never inside
    assert ((radius < 1.0 - 2 * margin).sum() > 100) and ((np.abs(query) > 1.0).any(1).sum() > 1000)
    assert not inside(np.zeros((0, 3)), frag, margin).any()


def test_a_composite_is_inside_where_one_of_its_placed_fragments_is():
    """Two unit spheres placed 3 apart as one composite (the greedy assembly's target): points
    inside either sphere are inside, the gap between them and the space around are not, exactly
    as each sphere alone says."""
    from sare_registrars.greedy import composite

    points, normals = _sphere(2000)
    frags = [_fragment(points, normals, np.zeros(len(points), bool)) for _ in range(2)]
    shifted = np.eye(4)
    shifted[0, 3] = 3.0
    joined, _, _ = composite(frags, {0: np.eye(4), 1: shifted}, {0: frags[0].fracture, 1: frags[1].fracture})
    assert len(joined.solids) == 2
    rng = np.random.default_rng(2)
    query = rng.uniform([-1.5, -1.5, -1.5], [4.5, 1.5, 1.5], (6000, 3))
    alone = inside(query, frags[0], 0.05) | inside(query - [3.0, 0.0, 0.0], frags[1], 0.05)
    got = inside(query, joined, 0.05)
    np.testing.assert_array_equal(got, alone)
    deep = (np.linalg.norm(query, axis=1) < 0.9) | (np.linalg.norm(query - [3.0, 0.0, 0.0], axis=1) < 0.9)
    assert got[deep].all() and not got[np.abs(query[:, 0] - 1.5) < 0.4].any()


def test_contact_is_a_fracture_sample_within_tolerance_with_opposed_normals():
    points, normals = _sphere(2000)
    fracture = points[:, 2] > 0.3
    frag = _fragment(points, normals, fracture)
    rng = np.random.default_rng(2)
    query = points[rng.choice(len(points), 600, replace=False)] * rng.uniform(0.9, 1.1, (600, 1))
    query_n = -query / np.linalg.norm(query, axis=1, keepdims=True)
    query_n[::3] *= -1  # a third faces the same way: not mating
    tol = 0.04
    hit, dist = contact(query, query_n, frag, tol)
    region = np.flatnonzero(fracture)
    gaps = np.linalg.norm(query[:, None] - points[region][None], axis=2)
    nearest = gaps.argmin(1)
    expected = (gaps.min(1) < tol) & ((query_n * normals[region[nearest]]).sum(1) < -0.5)
    np.testing.assert_array_equal(hit, expected)
    near = gaps.min(1) < tol
    np.testing.assert_allclose(dist[near], gaps.min(1)[near])
    assert np.isinf(dist[~near]).all() and hit.any() and (~hit).any()


def test_mating_icp_pulls_a_displaced_mate_back_onto_its_surface():
    """A wavy fracture surface and its mate (the same samples, normals reversed, slightly noisy),
    the mate displaced by ~4 degrees and a shift: the ICP, whose correspondences lie within its
    shrinking radius, recovers it."""
    rng = np.random.default_rng(3)
    xy = rng.uniform(-0.5, 0.5, (3000, 2))
    height = 0.1 * np.sin(3 * xy[:, 0]) * np.cos(2 * xy[:, 1])
    grad = np.stack([0.3 * np.cos(3 * xy[:, 0]) * np.cos(2 * xy[:, 1]), -0.2 * np.sin(3 * xy[:, 0]) * np.sin(2 * xy[:, 1])], 1)
    dst = np.column_stack([xy, height])
    dst_n = np.column_stack([-grad, np.ones(len(xy))])
    dst_n /= np.linalg.norm(dst_n, axis=1, keepdims=True)
    src, src_n = dst + rng.normal(0, 0.002, dst.shape), -dst_n
    offset = np.eye(4)
    offset[:3, :3] = Rotation.from_rotvec([0.05, -0.04, 0.03]).as_matrix()
    offset[:3, 3] = [0.03, -0.02, 0.01]
    found = mating_icp(src, src_n, dst, dst_n, offset, radius=0.2, min_radius=0.03, iterations=40)
    assert np.degrees(Rotation.from_matrix(found[:3, :3]).magnitude()) < 0.5
    assert np.linalg.norm(found[:3, 3]) < 5e-3
    assert np.degrees(Rotation.from_matrix(offset[:3, :3]).magnitude()) > 3.0


def _coarse_reference(rots, trans, src, src_n, lookup, target_n, cap, shifts=3):
    """The coarse search written out in numpy, as its docstring states it: ties in the trimmed
    set broken by sample order (a stable sort)."""
    turned, turned_n = np.einsum("hij,mj->hmi", rots, src), np.einsum("hij,mj->hmi", rots, src_n)
    trans, keep = trans.copy(), max(1, int(0.7 * len(src)))
    for step in range(shifts + 1):
        moved = turned + trans[:, None]
        d, idx = lookup.query(moved.reshape(-1, 3))
        d, idx = d.reshape(len(rots), -1), idx.reshape(len(rots), -1)
        opp = np.einsum("hmi,hmi->hm", turned_n, target_n[idx])
        d = np.where(opp < OPPOSED, np.minimum(d, cap), cap)
        if step == shifts:
            break
        order = np.argsort(d, axis=1, kind="stable")[:, :keep]
        trans += np.take_along_axis(lookup.points[idx] - moved, order[..., None], axis=1).mean(1)
    return np.sort(d, axis=1)[:, :keep].mean(1), trans


def test_compiled_coarse_search_equals_its_numpy_statement_and_recovers_a_known_offset():
    """On a sphere cap and a turned, shifted copy of part of it (normals reversed: a mate), the
    compiled search gives the numpy statement's costs and translations for 300 rotations, cap
    ties included; from the true rotation its translation steps pull a 0.02 offset back to the
    true position, at a cost near zero, while random rotations cost more."""
    points, normals = _sphere(4000, seed=2)
    cap_side = points[:, 2] > 0.3
    target, target_n = points[cap_side], normals[cap_side]
    spacing, cap = 0.03, 0.2
    lookup = NearestGrid(target, spacing, cap)
    true = Rotation.from_rotvec([0.3, -0.2, 0.5])
    part = np.flatnonzero(target[:, 2] > 0.6)[::7]
    src, src_n = true.inv().apply(target[part]) + [0.1, 0.2, -0.3], -true.inv().apply(target_n[part])
    rots = np.concatenate([true.as_matrix()[None], Rotation.random(299, random_state=4).as_matrix()])
    trans = np.asarray(target[part].mean(0)) - rots @ src.mean(0) + [0.02, 0.0, 0.0]
    costs, moved = coarse_costs(rots, trans, src, src_n, lookup, target_n, cap)
    ref_costs, ref_moved = _coarse_reference(rots, trans, src, src_n, lookup, target_n, cap)
    np.testing.assert_allclose(costs, ref_costs, rtol=0, atol=1e-12)
    np.testing.assert_allclose(moved, ref_moved, rtol=0, atol=1e-12)
    assert np.isclose(costs, cap).sum() > 10  # hypotheses whose kept samples are all at the cap: ties exercised
    true_t = true.apply(-np.array([0.1, 0.2, -0.3]))
    assert np.linalg.norm(moved[0] - true_t) < 1e-9 and costs[0] < 1e-9
    assert np.median(costs[1:]) > spacing


def test_coarse_rotations_turn_the_source_normal_onto_the_target_at_every_twist():
    """The first uniform draws come first; each of the 7 cone directions (the target and six
    tilted by tilt_deg about it) takes every twist, and every twisted rotation maps the source
    normal onto its direction, opposite normals included."""
    rng = np.random.default_rng(5)
    for source, target in [(rng.normal(size=3), rng.normal(size=3)), (np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, -1.0]))]:
        rots = coarse_rotations(source, target, twists=8, tilt_deg=12.0, random=5, rng=np.random.default_rng(1))
        assert rots.shape == (5 + 7 * 8, 3, 3)
        np.testing.assert_allclose(rots[:5], Rotation.random(5, random_state=np.random.default_rng(1)).as_matrix())
        a, b = source / np.linalg.norm(source), target / np.linalg.norm(target)
        mapped = rots[5:] @ a
        angles = np.degrees(np.arccos(np.clip(mapped @ b, -1, 1))).reshape(7, 8)
        np.testing.assert_allclose(angles[0], 0.0, atol=1e-4)
        np.testing.assert_allclose(angles[1:], 12.0, atol=1e-4)
        np.testing.assert_allclose(np.linalg.det(rots), 1.0)
        twist = rots[5:13] @ rots[5].T  # the twists about the target: distinct turns about b
        assert np.allclose(twist @ b, b[None]) and len({round(float(Rotation.from_matrix(t).magnitude()), 6) for t in twist}) == 5


def _cube(per_face: int = 900) -> tuple[np.ndarray, np.ndarray]:
    """Samples of the cube [-1, 1]^3 with outward normals, ``per_face`` per face on a grid."""
    side = int(per_face**0.5)
    u = (np.arange(side) + 0.5) / side * 2 - 1
    a, b = (g.ravel() for g in np.meshgrid(u, u))
    points, normals = [], []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            p = np.zeros((len(a), 3))
            p[:, axis], p[:, (axis + 1) % 3], p[:, (axis + 2) % 3] = sign, a, b
            n = np.zeros_like(p)
            n[:, axis] = sign
            points.append(p)
            normals.append(n)
    return np.concatenate(points), np.concatenate(normals)


def test_band_fallback_keeps_the_band_where_the_crease_split_loses_it():
    """A predicted band on a smooth sphere has no crease around it, so no smooth patch lies mostly
    inside it: the crisp fracture is empty, and with ``band_fallback`` the band itself is kept.
    On a cube whose marked face is a crease patch the crisp surface is the face, fallback or not."""
    points, normals = _sphere(3000)
    band = points[:, 2] > 0.5
    prob = band.astype(float)
    crisp = PreparedFragment.build(points, normals, prob, 0.5, 35.0, 0.03)
    kept = PreparedFragment.build(points, normals, prob, 0.5, 35.0, 0.03, band_fallback=0.5)
    assert not crisp.fracture.any()
    np.testing.assert_array_equal(kept.fracture, band)
    assert [sorted(p) for p in kept.patches] == [sorted(np.flatnonzero(band))]
    points, normals = _cube()
    face = points[:, 2] > 1 - 1e-9
    prob = np.where(face | ((points[:, 0] > 1 - 1e-9) & (points[:, 2] > 0.8)), 1.0, 0.0)  # the face, a strip of the next
    for fallback in (0.0, 0.5):
        frag = PreparedFragment.build(points, normals, prob, 0.5, 35.0, 0.03, band_fallback=fallback)
        np.testing.assert_array_equal(frag.fracture, face)


def test_band_fallback_outside_the_unit_interval_is_refused(registry):
    with pytest.raises(ConfigError, match="invalid value at 'test.band_fallback': must be <= 1, got 1.5"):
        registry.build("registrar", {"name": "fracture_match", "band_fallback": 1.5}, key="test")
