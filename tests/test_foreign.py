"""Other methods' prediction files: a GARF json_results file scores exactly like the equivalent
poses.json; RPF's per-sample metric files are aggregated as they are."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sare.cli.main import main
from sare.data.poses import PoseFileError, write_poses
from sare.eval.foreign import detect_format, read_garf, read_rpf_results


def _rigid(rng: np.random.Generator, spread: float = 1.0) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    T[:3, 3] = rng.uniform(-spread, spread, 3)
    return T


def _row(T: np.ndarray) -> list[float]:
    """GARF's [tx, ty, tz, qw, qx, qy, qz]."""
    return [*T[:3, 3], *Rotation.from_matrix(T[:3, :3]).as_quat(scalar_first=True)]


def write_garf(path: Path, pred: dict[str, np.ndarray], gt: dict[str, np.ndarray], mesh_scale: float, seed: int) -> None:
    """A json_results file in GARF's layout for predicted file-frame poses ``pred``: GARF's parts live
    in random canonical frames (``M_gt``: canonical -> assembled, in units divided by mesh_scale)."""
    rng = np.random.default_rng(seed)
    S, S_inv = np.diag([1 / mesh_scale] * 3 + [1]), np.diag([mesh_scale] * 3 + [1])
    gt_rows, pred_rows, noise_rows = [], [], []
    for name in gt:
        m_gt = _rigid(rng, 0.3)
        m_pred = S @ pred[name] @ np.linalg.inv(gt[name]) @ S_inv @ m_gt
        gt_rows.append(_row(m_gt))
        pred_rows.append(_row(m_pred))
        noise_rows.append(_row(_rigid(rng)))
    pieces = ",".join(Path(n).stem for n in gt)
    path.write_text(json.dumps({
        "name": "everyday/Box/abc/fractured_0", "num_parts": len(gt), "gt_trans_rots": gt_rows,
        "pred_trans_rots": [noise_rows, pred_rows], "part_acc": 0.0, "rmse_t": 0.0, "rmse_r": 0.0, "shape_cd": 0.0,
        "removal_pieces": "", "redundant_pieces": "", "pieces": pieces, "mesh_scale": mesh_scale}))


@pytest.fixture
def instance(tmp_path):
    from test_score_cli import scramble

    gt = scramble(tmp_path / "fractured_0", seed=3)
    rng = np.random.default_rng(11)
    pred = dict(gt)
    pred["piece_0.obj"] = _rigid(rng, 0.05) @ gt["piece_0.obj"]  # one part off, two in place
    pred = {n: _rigid(rng) @ T for n, T in pred.items()}  # in another global frame (aligned by the anchor)
    write_poses(tmp_path / "poses.json", pred)
    write_garf(tmp_path / "garf.json", pred, gt, mesh_scale=1.7, seed=5)
    return tmp_path, gt, pred


def test_garf_file_converts_to_the_same_poses(instance):
    tmp, gt, pred = instance
    poses = read_garf(tmp / "garf.json", gt)
    assert list(poses) == list(gt)
    for n in gt:
        np.testing.assert_allclose(poses[n], pred[n], atol=1e-9)
    assert detect_format(tmp / "garf.json") == "garf" and detect_format(tmp / "poses.json") == "poses"


@pytest.mark.parametrize("protocol", ["garf", "rpf"])
def test_garf_file_scores_like_the_equivalent_poses_json(instance, capsys, protocol):
    tmp, _, _ = instance
    results = []
    for pred, extra in ((tmp / "poses.json", []), (tmp / "garf.json", ["--format", "garf"]), (tmp / "garf.json", [])):
        assert main(["score", "--fragments", str(tmp / "fractured_0"), "--pred", str(pred), "--protocol", protocol, "--json", *extra]) == 0
        results.append(json.loads(capsys.readouterr().out.strip().splitlines()[-1]))
    assert 0 < results[0]["PA"] < 1  # a real case: the moved part is wrong
    for other in results[1:]:
        assert other["PA"] == results[0]["PA"]
        for m in ("CD", "RMSE_R", "RMSE_T") if protocol == "garf" else ("CD", "RE", "TE"):
            assert other[m] == pytest.approx(results[0][m], rel=1e-7, abs=1e-12)


def test_garf_folder_matches_instances_by_object_name(instance, capsys, tmp_path):
    tmp, gt, pred = instance
    root, results = tmp_path / "objects", tmp_path / "json_results"
    root.mkdir(), results.mkdir()
    (tmp / "fractured_0").rename(root / "fractured_0")
    (tmp / "garf.json").rename(results / "17.json")
    assert main(["score", "--fragments", str(root), "--pred", str(results), "--json"]) == 0
    row = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert row["name"] == "fractured_0" and 0 < row["PA"] < 1


def test_garf_file_errors_are_one_line(instance, tmp_path, capsys):
    tmp, gt, _ = instance
    data = json.loads((tmp / "garf.json").read_text())
    data["pieces"] = "piece_0,piece_1,piece_9"
    (tmp_path / "bad.json").write_text(json.dumps(data))
    with pytest.raises(PoseFileError, match="piece 'piece_9' matches no fragment"):
        read_garf(tmp_path / "bad.json", gt)
    assert main(["score", "--fragments", str(tmp / "fractured_0"), "--pred", str(tmp_path / "bad.json"), "--format", "garf"]) == 2
    assert capsys.readouterr().err.count("\n") == 1


def test_rpf_results_are_averaged_over_generations_and_aggregated(tmp_path, capsys):
    results = tmp_path / "results"
    results.mkdir()
    samples = [("everyday/a/f0", 3, [(1.0, 0.001, 2.0, 0.01), (0.0, 0.003, 4.0, 0.03)]), ("everyday/b/f1", 25, [(0.5, 0.002, 8.0, 0.02)])]
    for index, (name, k, gens) in enumerate(samples):
        for g, (pa, cd, re, te) in enumerate(gens):
            entry = {"name": name, "dataset": "everyday", "num_parts": k, "generation_idx": g, "scales": 1.0, "part_accuracy": pa,
                     "object_chamfer": cd, "rotation_error": re, "translation_error": te, "recall_at_5deg": 1.0}
            (results / f"everyday_sample{index:05d}_generation{g:02d}.json").write_text(json.dumps(entry))
    rows = {r["name"]: r for r in read_rpf_results(results)}
    assert rows["everyday/a/f0"]["PA"] == 0.5 and rows["everyday/a/f0"]["RE"] == 3.0 and rows["everyday/a/f0"]["generations"] == 2
    assert rows["everyday/b/f1"]["K"] == 25 and rows["everyday/b/f1"]["TE"] == 0.02
    assert main(["score", "--pred", str(results), "--protocol", "rpf"]) == 0
    table = capsys.readouterr().out
    assert "mean all" in table and "n=2" in table and "mean K 21-50" in table
    assert main(["score", "--pred", str(results)]) == 2
    assert "--protocol rpf" in capsys.readouterr().err
