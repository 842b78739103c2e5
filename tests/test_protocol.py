"""The evaluation protocol (issue 11): a fixed evaluation point set, GARF's frames for RMSE(R) /
RMSE(T), one scoring function for the evaluator and ``sare score``, and point-cloud inputs
treated like the same objects given as meshes (areas, fracture labels, normals)."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from sare.cli.main import main
from sare.data.dataset import FragmentDataset, PrepConfig
from sare.data.poses import write_poses
from sare.data.preprocess import (
    estimate_normals,
    evaluation_points,
    fragment_area,
    pose_object,
    sample_object,
)
from sare.data.sample import own_frame_points
from sare.eval.evaluator import score_sample
from sare.eval.metrics import garf_input_rotations, score_object
from sare.fragments import Fragment, FragmentSet
from sare.geometry.rotations import axis_angle_matrix, random_rotation


def rigid(R=None, t=(0.0, 0.0, 0.0)) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.eye(3) if R is None else R
    T[:3, 3] = t
    return T


def mesh_fragment(name: str, mesh: trimesh.Trimesh) -> Fragment:
    return Fragment(name, np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64))


def two_plates() -> FragmentSet:
    """Two 1 x 1 x 0.02 plates side by side in the assembled frame (own frame = assembled)."""
    a = trimesh.creation.box(extents=(1.0, 1.0, 0.02))
    b = trimesh.creation.box(extents=(1.0, 1.0, 0.02))
    b.apply_translation((1.0, 0.0, 0.0))
    return FragmentSet("plates", [mesh_fragment("a", a), mesh_fragment("b", b)], np.tile(np.eye(4), (2, 1, 1)))


def brute_chamfer(x: np.ndarray, y: np.ndarray) -> float:
    d = ((x[:, None, :] - y[None, :, :]) ** 2).sum(-1)
    return float(d.min(1).mean() + d.min(0).mean())


def test_dense_density_changes_the_verdict_the_fixed_evaluation_set_does_not(registry):
    """A 0.08 tangential slide of one plate: scored on the model's dense samples (the old rule)
    the part is correct at high M and wrong at low M; on the fixed evaluation points the verdict
    and CD are the same for every M and equal the brute-force Chamfer of those points."""
    fs = two_plates()
    alloc = registry.build("allocator", {"name": "area", "min_per_part": 4}, key="t")
    slide = rigid(t=(0.0, 0.08, 0.0))  # along the plate
    old, new = {}, {}
    for m in (16, 512):
        obj = sample_object(fs, alloc, m, np.random.default_rng(0), dense_per_query=4, min_dense=8, eval_points=5000)
        s = pose_object(obj, np.random.default_rng(1), rotate_parts=False)
        gt = np.stack([rigid(), rigid()])
        pred = np.stack([rigid(), slide])
        old[m] = score_object(own_frame_points(s), pred, gt, anchor=s.anchor, normalise=False)["part_cd"][1]
        new[m] = score_object(s.eval_points, pred, gt, anchor=s.anchor, normalise=False)["part_cd"][1]
    assert old[16] >= 0.01 > old[512], f"the old rule's verdict must depend on M: {old}"
    assert new[16] == new[512], "the evaluation points do not depend on M"
    plate_b = evaluation_points(fs.fragments, np.array([fragment_area(f) for f in fs.fragments]), 5000)[1]
    assert len(plate_b) == 2500
    hand = brute_chamfer(plate_b @ slide[:3, :3].T + slide[:3, 3], plate_b)
    assert new[16] == pytest.approx(hand, rel=1e-9)
    assert hand < 0.01  # a 0.08 slide over 2500 samples of a plate is within PA's threshold


def test_evaluation_points_follow_garf_allocation():
    fs = two_plates()
    small = trimesh.creation.box(extents=(0.1, 0.1, 0.02))
    frags = [*fs.fragments, mesh_fragment("c", small)]
    areas = np.array([fragment_area(f) for f in frags])
    pts = evaluation_points(frags, areas, 5000)
    counts = [len(p) for p in pts]
    assert sum(counts) == 5000
    expected = 20 + np.floor((5000 - 60) * areas / areas.sum()).astype(int)
    expected[np.argmax(expected)] += 5000 - expected.sum()
    assert counts == expected.tolist()
    again = evaluation_points(frags, areas, 5000)
    assert all(np.array_equal(a, b) for a, b in zip(pts, again, strict=True)), "fixed streams"


def test_garf_rmse_matches_garf_formula_on_a_hand_built_case():
    """GARF's poses map each part's centred, randomly rotated input frame into the assembled
    frame: GT (R_inᵀ, c), prediction (ΔR R_inᵀ, Δ c). RMSE(R): XYZ Euler (scipy's, as pytorch3d's
    matrix_to_euler_angles 'XYZ') wrapped differences, RMS over 3 angles, mean over parts."""
    rng = np.random.default_rng(0)
    pts = [rng.uniform(-0.3, 0.3, (400, 3)), rng.uniform(-0.1, 0.1, (150, 3)) + [0.2, 0.1, 0.0]]
    gt = np.stack([rigid(), rigid(random_rotation(rng), (0.5, 0.1, -0.2))])
    pred = gt.copy()
    pred[1] = rigid(axis_angle_matrix([1, 2, -1], 20.0), (0.03, -0.01, 0.02)) @ gt[1]  # moved in the assembled frame
    frames = random_rotation(np.random.default_rng(7), n=2)
    got = score_object(pts, pred, gt, input_rotations=frames, normalise=False)  # the formula in the files' units

    def euler(R):
        return Rotation.from_matrix(R).as_euler("XYZ", degrees=True)

    rmse_r, rmse_t = [], []
    for i in range(2):
        c = pts[i].mean(0) @ gt[i, :3, :3].T + gt[i, :3, 3]  # part centroid, assembled (GT) frame
        delta = pred[i] @ np.linalg.inv(gt[i])
        r_gt, r_pred = frames[i].T, delta[:3, :3] @ frames[i].T
        d = np.abs(euler(r_pred) - euler(r_gt)) % 360
        d = np.minimum(d, 360 - d)
        rmse_r.append(np.sqrt(np.mean(d**2)))
        rmse_t.append(np.sqrt(np.mean((delta[:3, :3] @ c + delta[:3, 3] - c) ** 2)))
    assert got["RMSE_R"] == pytest.approx(np.mean(rmse_r), rel=1e-9)
    assert got["RMSE_T"] == pytest.approx(np.mean(rmse_t), rel=1e-9)
    assert got["RMSE_R"] > 0 and rmse_r[0] == 0.0  # the anchor counts, with no error
    # a seed gives its own frames, and the same seed the same ones
    assert np.array_equal(garf_input_rotations(2, 5), garf_input_rotations(2, 5))
    assert not np.allclose(garf_input_rotations(2, 5), garf_input_rotations(2, 6))


def test_rmse_and_every_metric_are_unchanged_under_other_input_poses():
    """The same instance with each fragment in another own (file) frame: points p' = B p, poses
    T' = T B⁻¹. Nothing may change (the old dataset-frame RMSE did: identity GT, lever arm)."""
    rng = np.random.default_rng(1)
    pts = [rng.uniform(-0.3, 0.3, (300, 3)), rng.uniform(-0.1, 0.1, (120, 3)), rng.uniform(-0.2, 0.2, (200, 3))]
    gt = np.stack([rigid(), rigid(t=(0.5, 0, 0)), rigid(random_rotation(rng), (0, 0.4, 0.1))])
    pred = gt.copy()
    pred[1] = rigid(axis_angle_matrix([0, 0, 1], 25.0), (0.02, 0.01, 0)) @ gt[1]
    pred[2] = rigid(axis_angle_matrix([1, 0, 1], 10.0), (-0.03, 0, 0.05)) @ gt[2]
    for protocol in ("garf", "rpf"):
        base = score_object(pts, pred, gt, protocol=protocol, anchor=0)
        for seed in range(3):
            B = [rigid(random_rotation(np.random.default_rng([seed, i])), np.random.default_rng([seed, i]).uniform(-5, 5, 3)) for i in range(3)]
            pts2 = [p @ b[:3, :3].T + b[:3, 3] for p, b in zip(pts, B, strict=True)]
            inv = [np.linalg.inv(b) for b in B]
            other = score_object(pts2, np.stack([t @ i for t, i in zip(pred, inv, strict=True)]),
                                 np.stack([t @ i for t, i in zip(gt, inv, strict=True)]), protocol=protocol, anchor=0)
            for key in ("PA", "CD", "RMSE_R", "RMSE_T") if protocol == "garf" else ("PA", "CD", "RE", "TE"):
                assert other[key] == pytest.approx(base[key], rel=1e-7, abs=1e-12), (protocol, key)


def scrambled_instance(folder, seed: int) -> dict[str, np.ndarray]:
    """Three boxes written as float64 binary PLYs in random own frames, with gt_poses.json."""
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True)
    gt = {}
    for i, (ext, centre) in enumerate([((0.2, 0.3, 0.3), (-0.25, 0, 0)), ((0.3, 0.4, 0.4), (0, 0, 0)), ((0.2, 0.2, 0.2), (0.25, 0, 0))]):
        box = trimesh.creation.box(extents=ext)
        box.apply_translation(centre)
        pose = rigid(random_rotation(rng), rng.uniform(-1, 1, 3))
        box.apply_transform(np.linalg.inv(pose))
        box.export(folder / f"piece_{i}.ply")
        gt[f"piece_{i}.ply"] = pose
    write_poses(folder / "gt_poses.json", gt)
    return gt


@pytest.mark.parametrize("protocol", ["garf", "rpf"])
def test_sare_score_and_the_evaluator_agree_exactly(registry, tmp_path, capsys, protocol):
    scrambled_instance(tmp_path / "obj", 3)
    reader = registry.build("reader", {"name": "folder", "path": str(tmp_path / "obj")}, key="t")
    alloc = registry.build("allocator", {"name": "area", "min_per_part": 8}, key="t")
    ds = FragmentDataset(reader, alloc, PrepConfig(queries=48, dense_per_query=2), train=False)
    s = ds.get(0)
    rot, trans = s.gt_rel[:, :3, :3].copy(), s.gt_rel[:, :3, 3].copy()
    free = [i for i in range(3) if i != s.anchor]
    rot[free[0]] = axis_angle_matrix([0, 1, 1], 40.0) @ rot[free[0]]
    trans[free[1]] += [0.5, -0.3, 0.2]
    metrics, pred_T, _ = score_sample(s, rot, trans, protocol)
    write_poses(tmp_path / "pred.json", {f"{n}.ply": T for n, T in zip(s.names, pred_T, strict=True)})
    assert main(["score", "--fragments", str(tmp_path / "obj"), "--pred", str(tmp_path / "pred.json"), "--json", "--protocol", protocol]) == 0
    row = json.loads(capsys.readouterr().out.splitlines()[0])
    keys = ("PA", "CD", "RMSE_R", "RMSE_T") if protocol == "garf" else ("PA", "CD", "RE", "TE")
    assert {k: row[k] for k in keys} == {k: metrics[k] for k in keys}
    assert row["part_cd"] == metrics["part_cd"] and 0 < metrics["PA"] < 1
    # both equal GARF's formulas computed here by brute force on the evaluation points, in the
    # normalised frame (lengths over the GT assembly's longest bounding-box side)
    gt_pts = [p @ T[:3, :3].T + T[:3, 3] for p, T in zip(s.eval_points, s.gt_poses, strict=True)]
    pred_pts = [p @ T[:3, :3].T + T[:3, 3] for p, T in zip(s.eval_points, pred_T, strict=True)]
    pooled = np.concatenate(gt_pts)
    side = float(np.max(pooled.max(0) - pooled.min(0)))
    part_cd = [brute_chamfer(p / side, g / side) for p, g in zip(pred_pts, gt_pts, strict=True)]
    np.testing.assert_allclose(row["part_cd"], part_cd, rtol=1e-9, atol=1e-20)  # the anchor: 0 up to rounding
    assert row["PA"] == pytest.approx(np.mean(np.array(part_cd) < 0.01))
    if protocol == "garf":  # shape_cd: per point nn² to the other pooled assembly, both ways, per part then mean
        pp, gg = np.concatenate(pred_pts) / side, pooled / side
        d = ((pp[:, None] - gg[None]) ** 2).sum(-1)
        per_point = d.min(1) + d.min(0)
        ends = np.cumsum([len(p) for p in pred_pts])[:-1]
        assert row["CD"] == pytest.approx(np.mean([seg.mean() for seg in np.split(per_point, ends)]), rel=1e-9)


def test_score_json_never_prints_infinity(tmp_path, capsys, monkeypatch):
    import sare.cli.score_cmd as score_cmd

    gt = scrambled_instance(tmp_path / "obj", 4)
    write_poses(tmp_path / "pred.json", gt)
    real = score_cmd.score_object
    monkeypatch.setattr(score_cmd, "score_object", lambda *a, **k: {**real(*a, **k), "CD": float("inf"), "RMSE_T": float("nan")})
    assert main(["score", "--fragments", str(tmp_path / "obj"), "--pred", str(tmp_path / "pred.json"), "--json"]) == 0
    out = capsys.readouterr().out
    assert "Infinity" not in out and "NaN" not in out
    row = json.loads(out.splitlines()[0])
    assert row["CD"] is None and row["RMSE_T"] is None and row["non_finite"] == {"CD": "inf", "RMSE_T": "nan"}
    assert row["PA"] == 1.0


# --- point clouds ---------------------------------------------------------------------------------


def positive_rate(fs: FragmentSet, registry) -> float:
    alloc = registry.build("allocator", {"name": "area", "min_per_part": 16}, key="t")
    obj = sample_object(fs, alloc, 128, np.random.default_rng(0), dense_per_query=4)
    return float(np.mean(np.concatenate(obj.frac_label)))


def test_point_cloud_inputs_get_fracture_labels_like_meshes(registry, objects, tmp_path):
    """A PLY folder and an RPF HDF5 file without faces (surface samples of the same pieces):
    positive rates within 2x of the meshes' (the old rule labelled nearly every query)."""
    h5_path = tmp_path / "pc.hdf5"
    with h5py.File(h5_path, "w") as h5:
        h5.create_dataset("data_split/pc/val", data=np.array([f"pc/{fs.name}/f0".encode() for fs in objects]))
        for n, fs in enumerate(objects):
            folder = tmp_path / "ply" / fs.name
            folder.mkdir(parents=True)
            for i, frag in enumerate(fs.fragments):
                mesh = trimesh.Trimesh(frag.vertices, frag.faces, process=False)
                pts, _ = trimesh.sample.sample_surface(mesh, 2000, seed=n * 10 + i)
                trimesh.PointCloud(pts).export(folder / f"part_{i}.ply")
                h5.create_dataset(f"pc/{fs.name}/f0/{i}/vertices", data=np.asarray(pts, np.float32))
    hdf5 = registry.build("reader", {"name": "rpf_hdf5", "path": str(h5_path), "split": "val"}, key="t")
    for fs, key in zip(objects, hdf5.items(), strict=True):
        mesh_rate = positive_rate(fs, registry)
        folder = registry.build("reader", {"name": "folder", "path": str(tmp_path / "ply" / fs.name)}, key="t")
        ply = folder.read(folder.items()[0])
        from_h5 = hdf5.read(key)
        for pcs in (ply, from_h5):
            assert all(not f.is_mesh for f in pcs.fragments)
            rate = positive_rate(FragmentSet(fs.name, pcs.fragments, fs.poses), registry)
            assert mesh_rate / 2 <= rate <= 2 * mesh_rate, (fs.name, mesh_rate, rate)
        assert mesh_rate < 0.9


def test_point_cloud_area_anchor_and_scale_match_the_mesh(objects, registry):
    alloc = registry.build("allocator", {"name": "area", "min_per_part": 16}, key="t")
    fs = objects[2]  # four pieces
    pcs = []
    for i, f in enumerate(fs.fragments):
        pts, _ = trimesh.sample.sample_surface(trimesh.Trimesh(f.vertices, f.faces, process=False), 3000, seed=i)
        pcs.append(Fragment(f.name, np.asarray(pts), None))
    mesh_areas = np.array([fragment_area(f) for f in fs.fragments])
    pc_areas = np.array([fragment_area(f) for f in pcs])
    np.testing.assert_allclose(pc_areas, mesh_areas, rtol=0.15)
    mixed = FragmentSet(fs.name, [fs.fragments[0], *pcs[1:]], fs.poses)  # a mesh among point clouds
    a = sample_object(fs, alloc, 128, np.random.default_rng(0))
    b = sample_object(mixed, alloc, 128, np.random.default_rng(0))
    assert a.anchor == b.anchor == int(np.argmax(mesh_areas)), "the anchor is the largest area, never a point count"
    scale_a = pose_object(a, np.random.default_rng(0)).scale
    scale_b = pose_object(b, np.random.default_rng(0)).scale
    assert scale_b == pytest.approx(scale_a, rel=0.1), "one normalisation rule for meshes and point clouds"


def test_uniform_allocator_still_anchors_the_largest_area(objects, registry):
    uniform = registry.build("allocator", {"name": "uniform"}, key="t")
    fs = objects[2]
    areas = [fragment_area(f) for f in fs.fragments]
    assert int(np.argmax(areas)) != 0, "the test needs an object whose largest fragment is not the first"
    assert sample_object(fs, uniform, 128, np.random.default_rng(0)).anchor == int(np.argmax(areas))


def bowl(thickness: float) -> trimesh.Trimesh:
    """A closed hemispherical shell (outer radius 1), consistently outward-wound."""
    t = np.linspace(0, np.pi / 2, 40)
    outer = np.stack([np.sin(t), -np.cos(t)], 1)
    return trimesh.creation.revolve(np.vstack([outer, (1 - thickness) * outer[::-1]]), sections=64)


def centroid_rule(points: np.ndarray, normals: np.ndarray) -> np.ndarray:
    sign = np.sign(np.einsum("ij,ij->i", normals, points - points.mean(0)))
    return normals * np.where(sign == 0, 1, sign)[:, None]


@pytest.mark.parametrize("count", [1000, 3000])
def test_normals_of_a_concave_shell_point_outward(count):
    shell = bowl(0.2)
    assert shell.volume > 0
    pts, face = trimesh.sample.sample_surface(shell, count, seed=1)
    true = shell.face_normals[face]
    got = estimate_normals(np.asarray(pts))
    np.testing.assert_allclose(np.linalg.norm(got, axis=1), 1.0, atol=1e-9)
    agree = np.mean(np.einsum("ij,ij->i", got, true) > 0)
    centroid = np.mean(np.einsum("ij,ij->i", centroid_rule(np.asarray(pts), got), true) > 0)
    assert agree > 0.95 and centroid < 0.75, (agree, centroid)


# --- structure heads ----------------------------------------------------------------------------


def test_structure_metric_formulas_on_hand_values():
    from sare.eval.metrics import auroc, average_precision, f1_score

    scores = np.array([0.9, 0.8, 0.7, 0.6, 0.2])
    labels = np.array([1, 0, 1, 0, 0])
    assert auroc(scores, labels) == pytest.approx(5 / 6)  # positives beat 3 + 2 of the 6 pairs
    assert average_precision(scores, labels) == pytest.approx(0.5 * 1.0 + 0.5 * (2 / 3))
    assert f1_score(scores, labels) == pytest.approx(2 * 2 / (4 + 2))  # 4 predicted, 2 true, 2 hits
    assert auroc(np.array([0.5, 0.5]), np.array([1, 0])) == pytest.approx(0.5)  # ties count half
    assert np.isnan(auroc(scores, np.zeros(5)))


def test_contact_probabilities_have_no_self_pairs(batch):
    from sare_heads.heads import ContactHead

    head = ContactHead(width=8)
    h = torch_randn(batch.num_queries, 8)
    probs = head.probabilities(head(h, batch)).detach()
    assert probs.shape[-1] == probs.shape[-2]
    assert float(probs.diagonal(dim1=-2, dim2=-1).abs().max()) == 0.0
    off = ~np.eye(probs.shape[-1], dtype=bool)
    assert float(probs[:, off].min()) > 0.0


def torch_randn(*shape):
    import torch

    return torch.randn(*shape, generator=torch.Generator().manual_seed(0))


def test_head_metrics_appear_in_metrics_md_and_summary(registry, objects, tmp_path):
    from test_dataset import ListReader
    from test_viz import TINY_MODEL

    from sare.eval.evaluator import evaluate
    from sare.inference import Pipeline
    from sare.model.build import build_model

    alloc = registry.build("allocator", {"name": "area", "min_per_part": 8}, key="data.allocator")
    dataset = FragmentDataset(ListReader(objects), alloc, PrepConfig(queries=96, dense_per_query=3, eval_points=500), train=False)
    sampler = registry.build("sampler", {"name": "euler", "steps": 2}, key="eval.sampler")
    summary = evaluate(build_model(TINY_MODEL, registry), dataset, Pipeline(sampler), tmp_path, progress=False, buckets=[(2, 3), (4, 5)])
    md = (tmp_path / "metrics.md").read_text()
    assert "Protocol: garf (GARF, anchor-fixed" in md and "PA 95 % CI" in md
    for title in ("fracture AUROC", "fracture F1@0.5", "contact AP", "contact F1@0.5"):
        assert title in md
    assert "| K 2-3 | 2 |" in md and "| K 4-5 | 1 |" in md
    saved = json.loads((tmp_path / "summary.json").read_text())
    assert set(saved["structure"]) == {"K 2-3", "K 4-5", "all"} and saved["structure"] == json.loads(json.dumps(summary["structure"]))
    auc = saved["structure"]["all"]["fracture_AUROC"]
    assert 0.0 <= auc <= 1.0
