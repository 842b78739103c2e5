"""Posing an object for the model: canonical frames and part rotation keep the ground truth exact."""

from __future__ import annotations

import numpy as np
import pytest

from sare.data.preprocess import CANONICAL, pca_frame, pose_object, sample_object
from sare.geometry.rotations import random_rotation
from sare.plugins import load_plugins


@pytest.fixture(scope="module")
def obj():
    from conftest import fractured

    registry = load_plugins().registry
    fs = fractured(registry, "blob", 4, seed=2, fracturer="voronoi")
    alloc = registry.build("allocator", {"name": "area", "min_per_part": 8}, key="a")
    return sample_object(fs, alloc, 96, np.random.default_rng(0), dense_per_query=3)


def _apply(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    return p @ T[:3, :3].T + T[:3, 3]


@pytest.mark.parametrize("canonical", CANONICAL)
@pytest.mark.parametrize("rotate_parts", [True, False])
def test_gt_relative_pose_maps_inputs_onto_targets(obj, canonical, rotate_parts):
    s = pose_object(obj, np.random.default_rng(3), rotate_parts=rotate_parts, shuffle=True, canonical=canonical)
    ends = np.cumsum(s.counts)
    for i, (a, e) in enumerate(zip(ends - s.counts, ends, strict=True)):
        np.testing.assert_allclose(_apply(s.gt_rel[i], s.coord_in[a:e]), s.coord_gt[a:e], atol=1e-5)
        if s.hard[i]:
            np.testing.assert_allclose(s.coord_in[a:e], s.coord_gt[a:e], atol=1e-5)


def test_without_part_rotation_fragments_keep_their_orientation(obj):
    s = pose_object(obj, np.random.default_rng(3), rotate_parts=False, canonical="none")
    np.testing.assert_allclose(s.gt_rel[:, :3, :3], np.tile(np.eye(3), (len(s.counts), 1, 1)), atol=1e-12)
    assert np.linalg.norm(s.gt_rel[:, :3, 3], axis=1).max() > 0.1  # but they are displaced


def test_pca_parts_keeps_the_object_frame_and_ignores_how_parts_arrive(obj):
    a = pose_object(obj, np.random.default_rng(3), canonical="pca_parts")
    b = pose_object(obj, np.random.default_rng(4), canonical="pca_parts")  # other random part rotations
    np.testing.assert_allclose(a.coord_in, b.coord_in, atol=1e-6)
    # the anchor (and so the assembled frame) stays in the object's frame, only centred and scaled
    start = int(a.counts[: a.anchor].sum())
    anchor_gt = _apply(obj.poses[obj.anchor], obj.dense[obj.anchor][obj.query_idx[obj.anchor]])
    expected = (anchor_gt - a.anchor_center) / a.scale
    np.testing.assert_allclose(a.coord_in[start : start + a.counts[a.anchor]], expected, atol=1e-5)


def test_pca_frame_is_a_rotation_determined_by_the_shape():
    rng = np.random.default_rng(0)
    points = rng.normal(size=(500, 3)) * [3.0, 2.0, 0.5] + rng.exponential(size=(500, 3))  # skewed
    frame = pca_frame(points)
    np.testing.assert_allclose(frame @ frame.T, np.eye(3), atol=1e-10)
    assert np.linalg.det(frame) == pytest.approx(1.0)
    R = random_rotation(rng)
    np.testing.assert_allclose(pca_frame(points @ R.T) @ R, frame, atol=1e-8)


def test_unknown_canonical_mode_names_the_choices(obj):
    with pytest.raises(ValueError, match="pca_parts"):
        pose_object(obj, np.random.default_rng(0), canonical="pcaa")
