"""Regrouping (``fracture_match: regroup``): a subassembly settled in a wrong but self-consistent
pose is moved back as one body; a right assembly is left as it is."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tests.test_registrar import _instance, _prepared


def _setup(registry, family: str, pieces: int, seed: int):
    from sare_registrars.greedy import sample_area

    _, sample, surfaces, probs = _instance(registry, family, pieces, seed)
    r = registry.build("registrar", {"name": "fracture_match", "random_rotations": 64}, key="test")
    frags = _prepared(r, surfaces, probs)
    tol = r.tolerance * max(f.spacing for f in frags)
    truth = {i: np.asarray(sample.gt_rel[i], float) for i in range(pieces)}
    return sample, r, frags, [sample_area(f) for f in frags], tol, truth


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(Rotation.from_matrix(a[:3, :3] @ b[:3, :3].T).magnitude()))


@pytest.mark.parametrize("family,seed", [("blob", 5), ("box", 1), ("bowl", 0)])
def test_a_subassembly_turned_as_one_body_is_moved_back(registry, family, seed):
    """The two free fragments of a 3-piece object keep their mating with each other but are
    turned together by a half turn away from the anchor: no single fragment can be moved
    without breaking the pair, and regrouping moves the pair back to the true poses."""
    from sare_registrars.greedy import mated_share
    from sare_registrars.regroup import regroup

    sample, r, frags, areas, tol, truth = _setup(registry, family, 3, seed)
    anchor = sample.anchor
    pair = [f for f in range(3) if f != anchor]
    assert sample.contact[pair[0], pair[1]] > 0.5  # the pair mates: it can be turned as one body
    centre = np.concatenate([frags[f].points @ truth[f][:3, :3].T + truth[f][:3, 3] for f in pair]).mean(0)
    turn = np.eye(4)
    turn[:3, :3] = Rotation.from_rotvec([0.0, np.pi, 0.0]).as_matrix()
    turn[:3, 3] = centre - turn[:3, :3] @ centre + np.array([0.0, 0.0, 0.3])
    wrong = {**truth, **{f: turn @ truth[f] for f in pair}}
    assert mated_share(frags, areas, wrong, tol) < mated_share(frags, areas, truth, tol) - 0.2
    fixed = regroup(frags, areas, wrong, [anchor], r.pair, np.random.default_rng(0), tol, r.max_penetration, r.regroup_gain, 1)
    for f in pair:
        assert _angle(fixed[f], truth[f]) < 1.0
        assert np.linalg.norm(fixed[f][:3, 3] - truth[f][:3, 3]) < tol


def test_a_right_assembly_is_left_as_it_is(registry):
    """At the true poses no group move mates clearly more, so nothing moves."""
    from sare_registrars.regroup import regroup

    sample, r, frags, areas, tol, truth = _setup(registry, "blob", 4, 2)
    out = regroup(frags, areas, truth, [sample.anchor], r.pair, np.random.default_rng(0), tol, r.max_penetration, r.regroup_gain, 1)
    for f in truth:
        np.testing.assert_array_equal(out[f], truth[f])


def test_groups_are_connected_and_leave_a_connected_rest(registry):
    """At the true poses of a 4-piece blob the groups are free fragments alone and all free
    fragments together, each group and its rest connected over the fragments that touch; roots
    never move, and a lone fragment against a lone root is not a group."""
    from sare_registrars.regroup import _connected, _groups

    sample, _, frags, _, tol, truth = _setup(registry, "blob", 4, 2)
    groups = _groups(frags, truth, [sample.anchor], tol)
    assert groups and all(sample.anchor not in g for g in groups)
    free = set(range(4)) - {sample.anchor}
    assert all(len(g) == 1 or g == free for g in groups) and free in groups
    contact = {f: {o for o in range(4) if o != f and sample.contact[f, o] > 0.5} for f in range(4)}
    for g in groups:
        assert _connected(g, contact) and _connected(set(range(4)) - g, contact)
    two = {f: truth[f] for f in (sample.anchor, (sample.anchor + 1) % 4)}
    assert _groups(frags, two, [sample.anchor], tol) == []


def test_regroup_settings_are_checked(registry):
    from sare.errors import ConfigError

    with pytest.raises(ConfigError, match="invalid value at 'test.regroup': must be >= 0, got -1"):
        registry.build("registrar", {"name": "fracture_match", "regroup": -1}, key="test")
    with pytest.raises(ConfigError, match="invalid value at 'test.regroup_gain': must be <= 1, got 1.5"):
        registry.build("registrar", {"name": "fracture_match", "regroup_gain": 1.5}, key="test")
