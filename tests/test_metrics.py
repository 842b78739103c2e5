"""Metrics against hand-computed values: rotations, Chamfer, GARF and RPF protocols, pose files."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sare.data.poses import check_names, read_poses, write_poses
from sare.errors import SareError
from sare.eval.metrics import METRICS, aggregate, object_seed, score_object
from sare.eval.tables import markdown_table, write_csv
from sare.geometry.chamfer import chamfer, chamfer_torch
from sare.geometry.rotations import axis_angle_matrix, euler_xyz_deg, geodesic_deg, random_rotation


def pose(R=None, t=(0.0, 0.0, 0.0)) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.eye(3) if R is None else R
    T[:3, 3] = t
    return T


def lattice(n: int, spacing: float, origin=(0.0, 0.0, 0.0)) -> np.ndarray:
    g = np.arange(n) * spacing
    return np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3) + np.asarray(origin)


# --- rotations ------------------------------------------------------------------------------


def test_euler_xyz_matches_scipy_intrinsic_xyz():
    R = random_rotation(np.random.default_rng(0), n=200)
    expected = Rotation.from_matrix(R).as_euler("XYZ", degrees=True)
    np.testing.assert_allclose(euler_xyz_deg(R), expected, atol=1e-9)
    a, b, c = 20.0, -35.0, 110.0
    Rx, Ry, Rz = (axis_angle_matrix(ax, ang) for ax, ang in zip(np.eye(3), (a, b, c), strict=True))
    np.testing.assert_allclose(euler_xyz_deg(Rx @ Ry @ Rz), [a, b, c], atol=1e-9)


def test_random_rotation_is_rigid_and_geodesic_recovers_angle():
    R = random_rotation(np.random.default_rng(1), n=50)
    np.testing.assert_allclose(R.transpose(0, 2, 1) @ R, np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    Q = axis_angle_matrix([1.0, 2.0, 3.0], 40.0)
    np.testing.assert_allclose(geodesic_deg(R, R @ Q), 40.0, atol=1e-9)
    assert geodesic_deg(np.eye(3), axis_angle_matrix([0, 0, 1], 1e-5)) == pytest.approx(1e-5, rel=1e-6)
    assert geodesic_deg(np.eye(3), axis_angle_matrix([0, 1, 0], 180.0)) == pytest.approx(180.0)


# --- chamfer ---------------------------------------------------------------------------------


def test_chamfer_of_small_translation_is_two_d_squared():
    pts = lattice(4, 0.2)
    for d in (0.01, 0.05, 0.09):  # d < spacing / 2: each point's nearest neighbour is its own copy
        assert chamfer(pts, pts + [d, 0, 0]) == pytest.approx(2 * d * d, rel=1e-12)
    # asymmetric sets: one extra point at distance 1 from the set contributes only one direction
    extra = np.vstack([pts, [[-1.0, 0.0, 0.0]]])
    assert chamfer(pts, extra) == pytest.approx(1.0 / len(extra))


def test_chamfer_torch_matches_kdtree():
    rng = np.random.default_rng(2)
    a, b = rng.normal(size=(2, 3, 40, 3))
    import torch

    got = chamfer_torch(torch.tensor(a), torch.tensor(b)).numpy()
    np.testing.assert_allclose(got, [chamfer(x, y) for x, y in zip(a, b, strict=True)], rtol=1e-10)


# --- score_object ----------------------------------------------------------------------------


def two_parts(rng=None):
    rng = rng or np.random.default_rng(3)
    big = rng.uniform(-0.3, 0.3, size=(300, 3))  # the anchor: most points
    small = rng.uniform(-0.1, 0.1, size=(100, 3))
    gt = np.stack([pose(t=(0.0, 0.0, 0.0)), pose(t=(0.5, 0.0, 0.0))])
    return [big, small], gt


@pytest.mark.parametrize("protocol", ["garf", "rpf"])
def test_identical_prediction_is_perfect(protocol):
    pts, gt = two_parts()
    gt[1] = pose(random_rotation(np.random.default_rng(4)), (0.5, 0.1, -0.2))
    s = score_object(pts, gt.copy(), gt, protocol=protocol)
    assert s["protocol"] == protocol and s["K"] == 2 and s["anchor"] == 0
    assert s["PA"] == 1.0 and s["CD"] == 0.0 and s["part_correct"] == [True, True]
    errors = ("RMSE_R", "RMSE_T") if protocol == "garf" else ("RE", "TE")
    assert all(s[k] == pytest.approx(0.0, abs=1e-6) for k in errors)


def test_known_rotation_and_translation_errors():
    pts, gt = two_parts()
    pred = gt.copy()
    dt = np.array([0.01, 0.02, -0.02])
    pred[1] = gt[1] @ pose(axis_angle_matrix([0, 0, 1], 30.0))
    pred[1, :3, 3] += dt
    identity_frames = np.tile(np.eye(3), (2, 1, 1))  # GARF input frames not rotated: GT rotation = I
    garf = score_object(pts, pred, gt, protocol="garf", input_rotations=identity_frames)
    # lengths are in the object's normalised frame: the GT assembly's longest bounding-box side
    assembled = np.vstack([p @ T[:3, :3].T + T[:3, 3] for p, T in zip(pts, gt, strict=True)])
    side = float(np.max(assembled.max(0) - assembled.min(0)))
    assert garf["scale"] == pytest.approx(side)
    # Euler XYZ of Rz(30) is (0, 0, 30): part RMS = sqrt(30^2 / 3); the anchor adds a 0 to the mean
    assert garf["RMSE_R"] == pytest.approx(np.sqrt(900 / 3) / 2)
    # RMSE(T) is the displacement of the part's centroid c (here at the origin of its own frame
    # plus its mean point): Rz(30) turns the mean point about the own-frame origin
    c_own = pts[1].mean(0)
    moved = pred[1, :3, :3] @ c_own + pred[1, :3, 3] - (gt[1, :3, :3] @ c_own + gt[1, :3, 3])
    assert garf["RMSE_T"] == pytest.approx(np.sqrt(np.mean(moved**2)) / side / 2)
    rpf = score_object(pts, pred, gt, protocol="rpf")
    assert rpf["RE"] == pytest.approx(30.0 / 2)  # non-anchor sum over all K parts
    residual = pred[1] @ np.linalg.inv(gt[1])  # RPF's residual, about the assembled-frame origin
    assert rpf["TE"] == pytest.approx(np.linalg.norm(residual[:3, 3]) / side / 2)
    # a generic axis: geodesic angle is exact, whatever the Euler angles are
    pred[1] = gt[1] @ pose(axis_angle_matrix([1, -2, 0.5], 50.0))
    assert score_object(pts, pred, gt, protocol="rpf")["RE"] == pytest.approx(25.0)


def test_euler_difference_wraps_around():
    pts, gt = two_parts()
    gt[1] = pose(axis_angle_matrix([1, 0, 0], 179.0), (0.5, 0, 0))
    pred = gt.copy()
    pred[1] = pose(axis_angle_matrix([1, 0, 0], -179.0), (0.5, 0, 0))
    frames = np.stack([np.eye(3), axis_angle_matrix([1, 0, 0], 179.0).T])  # GARF GT rotation (R_in^T) = Rx(179)
    assert score_object(pts, pred, gt, input_rotations=frames)["RMSE_R"] == pytest.approx(np.sqrt(4 / 3) / 2)


@pytest.mark.parametrize("protocol", ["garf", "rpf"])
def test_part_accuracy_flips_at_threshold(protocol):
    anchor = lattice(5, 0.2)  # 125 points
    part = lattice(4, 0.2)  # 64 points, placed far from the anchor
    gt = np.stack([pose(), pose(t=(10.0, 0, 0))])
    for d, correct in ((0.0705, True), (0.0710, False)):  # 2 d^2 = 0.00994 vs 0.01008
        pred = gt.copy()
        pred[1, 0, 3] += d
        s = score_object([anchor, part], pred, gt, protocol=protocol, normalise=False)  # the files' units
        assert s["part_cd"][1] == pytest.approx(2 * d * d)
        assert s["part_correct"] == [True, correct]
        assert s["PA"] == (1.0 if correct else 0.5)
        if protocol == "garf":  # GARF's shape_cd: per-part means (anchor 0, part 2 d^2), averaged over parts
            assert s["CD"] == pytest.approx(d * d)
        else:  # RPF's object Chamfer of the pooled assemblies
            assert s["CD"] == pytest.approx(2 * 64 * d * d / (125 + 64))


@pytest.mark.parametrize("protocol", ["garf", "rpf"])
def test_scores_do_not_depend_on_the_unit(protocol):
    """The same assembly (a part slid by 0.05 and turned 20°) in metres, millimetres or ×0.01: every
    metric is equal, since lengths are divided by the GT assembly's longest side (hand-computed)."""
    pts, gt = two_parts()
    pred = gt.copy()
    pred[1] = pose(axis_angle_matrix([0, 1, 1], 20.0), (0.55, 0.0, 0.0))
    assembled = np.vstack([p @ T[:3, :3].T + T[:3, 3] for p, T in zip(pts, gt, strict=True)])
    side = float(np.max(assembled.max(0) - assembled.min(0)))
    results = []
    for unit in (0.01, 1.0, 100.0):
        scaled = [p * unit for p in pts]
        g, q = gt.copy(), pred.copy()
        g[:, :3, 3] *= unit
        q[:, :3, 3] *= unit
        results.append(score_object(scaled, q, g, protocol=protocol))
        assert results[-1]["scale"] == pytest.approx(side * unit)
    for key in METRICS[protocol] + ("part_cd",):
        assert results[0][key] == pytest.approx(results[1][key], rel=1e-9)
        assert results[2][key] == pytest.approx(results[1][key], rel=1e-9)
    plain = score_object(pts, pred, gt, protocol=protocol, normalise=False)
    assert results[1]["part_cd"][1] == pytest.approx(plain["part_cd"][1] / side**2)  # CD is squared


def test_input_rotations_are_drawn_per_object():
    """Two different objects draw different GARF input frames, while the same object with its
    points moved by float noise draws the same ones (the seed is the object's, not a fixed stream)."""
    pts, gt = two_parts()
    other_pts, other_gt = two_parts(np.random.default_rng(11))
    assembled = [p @ T[:3, :3].T + T[:3, 3] for p, T in zip(pts, gt, strict=True)]
    other = [p @ T[:3, :3].T + T[:3, 3] for p, T in zip(other_pts, other_gt, strict=True)]
    assert object_seed(assembled) != object_seed(other)
    assert object_seed(assembled) == object_seed([a + 1e-9 for a in assembled])


def test_rpf_matching_accepts_swapped_interchangeable_parts():
    rng = np.random.default_rng(5)
    cube = rng.uniform(-0.1, 0.1, size=(80, 3))
    anchor = rng.uniform(-0.3, 0.3, size=(200, 3))
    gt = np.stack([pose(), pose(t=(1, 0, 0)), pose(t=(0, 1, 0))])
    pred = gt[[0, 2, 1]]
    garf = score_object([anchor, cube, cube], pred, gt, protocol="garf")
    rpf = score_object([anchor, cube, cube], pred, gt, protocol="rpf")
    assert garf["PA"] == pytest.approx(1 / 3)
    assert rpf["PA"] == 1.0 and rpf["match"] == [0, 2, 1] and rpf["TE"] == pytest.approx(0.0)


def test_score_object_rejects_bad_shapes():
    pts, gt = two_parts()
    with pytest.raises(ValueError, match="expected poses"):
        score_object(pts, gt[:1], gt)
    with pytest.raises(ValueError, match="unknown protocol"):
        score_object(pts, gt, gt, protocol="nope")


# --- aggregation and tables ------------------------------------------------------------------


def row(K, pa, subset=None):
    r = {"protocol": "garf", "K": K, "PA": pa, "CD": 0.002, "RMSE_R": 10.0 * pa, "RMSE_T": 0.01}
    return r | ({"subset": subset} if subset else {})


def test_aggregate_buckets_and_subsets(tmp_path):
    rows = [
        row(3, 1.0, "everyday"),
        row(10, 0.5, "everyday"),
        row(30, 0.2, "artifact"),
        row(60, 0.0, "artifact"),
    ]
    agg = aggregate(rows)
    g = agg["groups"]
    assert agg["protocol"] == "garf"
    assert list(g) == [
        "artifact K 21-50",
        "artifact all",
        "everyday K 2-20",
        "everyday all",
        "K 2-20",
        "K 21-50",
        "all",
    ]
    assert g["K 2-20"]["n"] == 2 and g["K 2-20"]["PA"] == pytest.approx(0.75)
    assert g["K 21-50"]["PA"] == pytest.approx(0.2)  # K=60 is outside both buckets
    assert g["all"]["n"] == 4 and g["all"]["PA"] == pytest.approx(0.425)
    table = markdown_table(agg)
    assert table.startswith("Protocol: garf")
    assert "| K 2-20 | 2 | 75.00 | 50.0–100.0 | 2.00 | 7.50 | 1.00 |" in table  # PA, its 95 % interval, CD, RMSEs
    write_csv(agg, tmp_path / "t.csv")
    with open(tmp_path / "t.csv") as f:
        lines = list(csv.DictReader(f))
    assert lines[-1]["group"] == "all" and float(lines[-1]["PA"]) == pytest.approx(0.425)
    with pytest.raises(ValueError, match="one protocol"):
        aggregate([row(3, 1.0), {**row(3, 1.0), "protocol": "rpf"}])


# --- pose files ------------------------------------------------------------------------------


def test_pose_file_round_trip(tmp_path):
    rng = np.random.default_rng(6)
    poses = {f"piece_{i}.obj": pose(random_rotation(rng), rng.normal(size=3)) for i in range(3)}
    write_poses(tmp_path / "p.json", poses, method="test")
    back = read_poses(tmp_path / "p.json")
    assert list(back) == list(poses)
    for name in poses:
        np.testing.assert_array_equal(back[name], poses[name])
    assert json.loads((tmp_path / "p.json").read_text())["method"] == "test"
    assert [p.name for p in tmp_path.iterdir()] == ["p.json"]  # no temp file left behind


@pytest.mark.parametrize(
    "transform, message",
    [
        ([[1, 0, 0], [0, 1, 0], [0, 0, 1]], "4x4"),
        ("identity", "4x4"),
        (np.diag([1.0, 1, 1, 1]).tolist()[:3] + [[0, 0, 0, float("nan")]], "non-finite"),
        ([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1]], "last row"),
        (np.diag([1.01, 1, 1, 1]).tolist(), "not rigid"),
        (np.diag([-1.0, 1, 1, 1]).tolist(), "not rigid"),
    ],
)
def test_pose_file_rejects_bad_transforms(tmp_path, transform, message):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps({"fragments": [{"name": "a.obj", "transform": transform}]}))
    with pytest.raises(SareError, match=message) as info:
        read_poses(path)
    assert "\n" not in str(info.value) and "a.obj" in str(info.value)


def test_pose_file_errors_are_one_line(tmp_path):
    with pytest.raises(SareError, match="not found"):
        read_poses(tmp_path / "missing.json")
    (tmp_path / "x.json").write_text("{not json")
    with pytest.raises(SareError, match="not valid JSON"):
        read_poses(tmp_path / "x.json")
    (tmp_path / "y.json").write_text('{"poses": []}')
    with pytest.raises(SareError, match="expected"):
        read_poses(tmp_path / "y.json")
    poses = {"piece_0.obj": np.eye(4), "piece_9.obj": np.eye(4)}
    with pytest.raises(SareError, match="missing piece_1.obj; unknown piece_9.obj") as info:
        check_names(poses, ["piece_0.obj", "piece_1.obj"], "pred.json")
    assert "\n" not in str(info.value)
