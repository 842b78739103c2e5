"""`sare score` on tiny scrambled instances written here (boxes in their own frames + GT poses)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from sare.cli.main import main
from sare.data.poses import write_poses
from sare.geometry.rotations import axis_angle_matrix, random_rotation

# three boxes stacked along x in the assembled frame; the middle one has the largest area
BOXES = [((0.2, 0.3, 0.3), (-0.25, 0, 0)), ((0.3, 0.4, 0.4), (0.0, 0, 0)), ((0.2, 0.2, 0.2), (0.25, 0, 0))]


def rigid(R, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def scramble(folder: Path, seed: int, unit: float = 1.0) -> dict[str, np.ndarray]:
    """Write piece_<i>.obj in random own frames and gt_poses.json mapping them back; ``unit``
    scales the whole instance (pieces and translations)."""
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True)
    gt = {}
    for i, (extents, centre) in enumerate(BOXES):
        box = trimesh.creation.box(extents=np.multiply(extents, unit))
        box.apply_translation(np.multiply(centre, unit))  # assembled frame
        pose = rigid(random_rotation(rng), rng.uniform(-1, 1, 3) * unit)
        box.apply_transform(np.linalg.inv(pose))  # own frame: pose maps it back
        box.export(folder / f"piece_{i}.obj")
        gt[f"piece_{i}.obj"] = pose
    write_poses(folder / "gt_poses.json", gt)
    return gt


def score(capsys, *args) -> tuple[int, list[dict], str]:
    rc = main(["score", *map(str, args)])
    out, err = capsys.readouterr()
    rows = [json.loads(line) for line in out.splitlines() if line.startswith("{")]
    return rc, rows, err


def test_gt_poses_score_perfectly(tmp_path, capsys):
    gt = scramble(tmp_path / "obj", 0)
    write_poses(tmp_path / "pred.json", gt)
    rc, rows, _ = score(capsys, "--fragments", tmp_path / "obj", "--pred", tmp_path / "pred.json", "--json")
    assert rc == 0 and len(rows) == 1
    r = rows[0]
    assert (r["name"], r["protocol"], r["K"], r["anchor"]) == ("obj", "garf", 3, "piece_1.obj")
    assert r["PA"] == 1.0 and r["CD"] == pytest.approx(0, abs=1e-20)
    assert r["RMSE_R"] == pytest.approx(0, abs=1e-6) and r["RMSE_T"] == pytest.approx(0, abs=1e-9)


def test_anchor_alignment_removes_global_motion_and_keeps_real_errors(tmp_path, capsys):
    gt = scramble(tmp_path / "obj", 1)
    G = rigid(axis_angle_matrix([1, 1, 0], 70.0), [3.0, -2.0, 0.5])  # another global frame
    pred = {n: G @ T for n, T in gt.items()}
    write_poses(tmp_path / "moved.json", pred)
    rc, rows, _ = score(capsys, "--fragments", tmp_path / "obj", "--pred", tmp_path / "moved.json", "--json")
    assert rc == 0
    assert rows[0]["PA"] == 1.0 and rows[0]["CD"] == pytest.approx(0, abs=1e-12)
    assert rows[0]["RMSE_R"] == pytest.approx(0, abs=1e-5) and rows[0]["RMSE_T"] == pytest.approx(0, abs=1e-9)
    # now also shift piece_2 by 0.2 in the assembled frame: only that part is wrong
    shift = rigid(np.eye(3), [0.0, 0.2, 0.0])
    pred["piece_2.obj"] = G @ shift @ gt["piece_2.obj"]
    write_poses(tmp_path / "moved.json", pred)
    rc, rows, _ = score(
        capsys,
        "--fragments",
        tmp_path / "obj",
        "--pred",
        tmp_path / "moved.json",
        "--json",
        "--protocol",
        "rpf",
    )
    r = rows[0]
    assert r["protocol"] == "rpf" and r["part_correct"] == [True, True, False]
    assert r["PA"] == pytest.approx(2 / 3) and r["RE"] == pytest.approx(0, abs=1e-5)
    # lengths are in the normalised frame: the stacked boxes span 0.7 along x
    assert r["scale"] == pytest.approx(0.7, rel=0.01) and r["TE"] == pytest.approx(0.2 / 3 / r["scale"])


def test_same_pa_in_any_unit(tmp_path, capsys):
    """The same poses on pieces given ×0.01, ×1 and ×100: equal PA and errors. Before the
    normalisation, ×100 scored 1/K for a perfect assembly's small slips and ×0.01 all-correct
    for doing nothing."""
    rows = {}
    for unit in (0.01, 1.0, 100.0):
        gt = scramble(tmp_path / f"u{unit}", 4, unit=unit)
        # piece_2 slid by 0.03 (in the assembled frame, in the pieces' unit): CD 2*(0.03/0.7)^2 = 0.0037 < 0.01,
        # piece_0 slid by 0.3 (wrong in any unit)
        pred = dict(gt)
        pred["piece_2.obj"] = rigid(np.eye(3), [0.0, 0.03 * unit, 0.0]) @ gt["piece_2.obj"]
        pred["piece_0.obj"] = rigid(np.eye(3), [0.0, 0.0, 0.3 * unit]) @ gt["piece_0.obj"]
        write_poses(tmp_path / f"pred{unit}.json", pred)
        rc, got, _ = score(capsys, "--fragments", tmp_path / f"u{unit}", "--pred", tmp_path / f"pred{unit}.json", "--json")
        assert rc == 0
        rows[unit] = got[0]
    assert rows[1.0]["part_correct"] == [False, True, True]
    for unit in (0.01, 100.0):
        assert rows[unit]["part_correct"] == rows[1.0]["part_correct"]
        for key in ("PA", "CD", "RMSE_R", "RMSE_T"):
            assert rows[unit][key] == pytest.approx(rows[1.0][key], rel=1e-4, abs=1e-12)  # the samples of a scaled mesh differ in the last bits


def test_folder_of_instances_and_table(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "160")  # rich's console width
    for name, seed in (("a", 2), ("b", 3)):
        gt = scramble(tmp_path / "data" / name, seed)
        write_poses(tmp_path / "preds" / name / "poses.json", gt)
    rc, rows, _ = score(capsys, "--fragments", tmp_path / "data", "--pred", tmp_path / "preds", "--json")
    assert rc == 0 and [r["name"] for r in rows] == ["a", "b"] and all(r["PA"] == 1.0 for r in rows)
    rc = main(["score", "--fragments", str(tmp_path / "data"), "--pred", str(tmp_path / "preds")])
    out = capsys.readouterr().out
    assert rc == 0 and "protocol: garf" in out and "mean K 2-20" in out and "100.00" in out


def test_point_cloud_pieces_use_their_vertices(tmp_path, capsys):
    gt = scramble(tmp_path / "obj", 4)
    for name in gt:  # replace the meshes by point clouds of their surface
        mesh = trimesh.load(tmp_path / "obj" / name)
        count = {"piece_0.obj": 300, "piece_1.obj": 500, "piece_2.obj": 200}[name]  # anchor: piece_1
        pts, _ = trimesh.sample.sample_surface(mesh, count, seed=0)
        trimesh.PointCloud(pts).export(tmp_path / "obj" / name.replace(".obj", ".ply"))
    renamed = {n.replace(".obj", ".ply"): T for n, T in gt.items()}
    write_poses(tmp_path / "obj" / "gt_poses.json", renamed)
    perturbed = dict(renamed)
    perturbed["piece_0.ply"] = rigid(axis_angle_matrix([0, 0, 1], 90.0), [0, 0, 0]) @ renamed["piece_0.ply"]
    write_poses(tmp_path / "pred.json", perturbed)
    rc, rows, _ = score(capsys, "--fragments", tmp_path / "obj", "--pred", tmp_path / "pred.json", "--json")
    assert rc == 0 and rows[0]["anchor"] == "piece_1.ply" and rows[0]["part_correct"] == [False, True, True]


def test_errors_are_one_line_exit_2(tmp_path, capsys):
    gt = scramble(tmp_path / "obj", 5)
    rc, _, err = score(capsys, "--fragments", tmp_path / "obj", "--pred", tmp_path / "nope.json")
    assert rc == 2 and "not found" in err and err.count("\n") == 1
    write_poses(tmp_path / "pred.json", {n: T for n, T in gt.items() if n != "piece_2.obj"})
    rc, _, err = score(capsys, "--fragments", tmp_path / "obj", "--pred", tmp_path / "pred.json")
    assert rc == 2 and "missing piece_2.obj" in err and err.count("\n") == 1
    bad = json.loads((tmp_path / "obj" / "gt_poses.json").read_text())
    bad["fragments"][0]["transform"][0][0] = 2.0
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    rc, _, err = score(capsys, "--fragments", tmp_path / "obj", "--pred", tmp_path / "bad.json")
    assert rc == 2 and "not rigid" in err and "piece_0.obj" in err
    (tmp_path / "obj" / "piece_0.obj").write_text("not a mesh\n")
    write_poses(tmp_path / "pred.json", gt)
    rc, _, err = score(capsys, "--fragments", tmp_path / "obj", "--pred", tmp_path / "pred.json")
    assert rc == 2 and "piece_0.obj" in err and err.count("\n") == 1
    (tmp_path / "obj" / "piece_1.obj").unlink()
    write_poses(tmp_path / "pred.json", gt)
    rc, _, err = score(capsys, "--fragments", tmp_path / "obj", "--pred", tmp_path / "pred.json")
    assert rc == 2 and "piece_1.obj" in err
    rc, _, err = score(capsys, "--fragments", tmp_path, "--pred", tmp_path / "pred.json")
    assert rc == 2 and "must be a folder" in err
