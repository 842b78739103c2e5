"""`sare assemble` frame bookkeeping: with a model that predicts the true assembly, the poses it
writes map scrambled pieces back onto the original object (scored by `sare score`)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from sare.cli.main import main
from sare.model.sare_gen import SAReGen


@pytest.fixture
def scrambled(registry, tmp_path) -> tuple[Path, dict[str, np.ndarray]]:
    from conftest import fractured

    from sare.data.mesh_io import save_mesh
    from sare.data.scramble import scramble_fracture

    fs = fractured(registry, "blob", 3, seed=5, fracturer="voronoi")
    src = tmp_path / "fractured_0"
    for f in fs.fragments:
        save_mesh(f, src / f"{f.name}.obj")
    scramble_fracture(src, tmp_path / "inst", seed=7)
    gt = json.loads((tmp_path / "inst" / "gt_poses.json").read_text())
    return tmp_path / "inst", {f["name"]: np.array(f["transform"]) for f in gt["fragments"]}


def test_assemble_with_true_assembly_scores_perfectly(registry, scrambled, tmp_path, monkeypatch, capsys):
    inst, gt = scrambled
    from sare.model.build import build_model
    from sare.model.checkpoint import save_weights

    model_cfg = {
        "encoder": {"name": "shapevae", "width": 32, "heads": 2, "num_layers": 1, "embed_dim": 16, "num_freqs": 4, "frozen": False},
        "backbone": {"name": "dit", "width": 32, "num_layers": 2, "heads": 2, "ff_mult": 2, "time_dim": 32, "fourier_freqs": 4},
        "heads": ["fracture", "contact"], "head_layer": 1, "max_parts": 8, "fourier_freqs": 4,
    }
    meta = {"model": model_cfg, "timestep": "uniform",
            "data": {"queries": 96, "dense_per_query": 3, "min_dense": 64, "allocator": {"name": "area", "min_per_part": 8},
                     "max_parts": 8, "frac_tau": None, "contact_min_queries": 3, "canonical": "none"}}
    save_weights(tmp_path / "model.safetensors", build_model(model_cfg, registry), meta)

    import sare.assemble as assemble_mod

    def true_assembly(self, batch, sampler, noise, guide=None, structure_time=0.0):
        """coords = the GT placement of every query relative to the anchor's given pose."""
        from sare.geometry.kabsch import kabsch_segments
        from sare.model.sare_gen import Prediction

        sample = captured["sample"]
        anchor = sample.names[sample.anchor]
        to_anchor = np.linalg.inv(gt[anchor])
        coords = []
        for i, name in enumerate(sample.names):
            rel = to_anchor @ gt[name]  # own frame -> anchor's given frame (file units)
            start, end = int(sample.counts[:i].sum()), int(sample.counts[: i + 1].sum())
            q = sample.coord_in[start:end].astype(np.float64)
            own = q @ sample.input_rot[i] * sample.scale + sample.input_center[i]
            placed = own @ rel[:3, :3].T + rel[:3, 3]
            coords.append((placed - sample.anchor_center) / sample.scale)
        c = torch.tensor(np.concatenate(coords), dtype=torch.float32)
        rot, trans = kabsch_segments(batch.coord_in, c, batch.offset_part)
        return Prediction(c, rot, trans, {}, noise)

    captured = {}
    real_pose = assemble_mod.pose_object

    def capture(*a, **kw):
        captured["sample"] = real_pose(*a, **kw)
        return captured["sample"]

    monkeypatch.setattr(assemble_mod, "pose_object", capture)
    monkeypatch.setattr(SAReGen, "predict", true_assembly)
    out = tmp_path / "result"
    assert main(["assemble", str(inst), "--checkpoint", str(tmp_path / "model.safetensors"), "--out", str(out)]) == 0
    poses = json.loads((out / "poses.json").read_text())
    assert sorted(f["name"] for f in poses["fragments"]) == sorted(gt)
    assert (out / "assembled.ply").stat().st_size > 0 and json.loads((out / "report.json").read_text())["anchor"]
    capsys.readouterr()
    rc = main(["score", "--fragments", str(inst), "--pred", str(out / "poses.json"), "--gt", str(inst / "gt_poses.json"), "--json"])
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rc == 0 and result["PA"] == 1.0 and result["CD"] < 1e-10 and result["RMSE_R"] < 1e-4, result


def test_assemble_rejects_bad_inputs(tmp_path, capsys):
    assert main(["assemble", str(tmp_path / "missing.obj"), str(tmp_path / "b.obj"), "--checkpoint", "x", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "fragment file not found" in err and err.count("\n") == 1


def test_assemble_flow_check_follows_the_run_unless_told(registry, scrambled, tmp_path):
    """A point evaluated with ``eval.flow_check`` has ``sare assemble --run`` check the registrar's
    assembly with the flow (``flow_error`` per fragment in report.json); ``--no-flow-check`` turns
    it off."""
    inst, _ = scrambled
    import yaml

    from sare.model.build import build_model
    from sare.model.checkpoint import save_weights

    model_cfg = {
        "encoder": {"name": "shapevae", "width": 32, "heads": 2, "num_layers": 1, "embed_dim": 16, "num_freqs": 4, "frozen": False},
        "backbone": {"name": "dit", "width": 32, "num_layers": 2, "heads": 2, "ff_mult": 2, "time_dim": 32, "fourier_freqs": 4},
        "heads": ["fracture", "contact"], "head_layer": 1, "max_parts": 8, "fourier_freqs": 4,
    }
    meta = {"model": model_cfg, "timestep": "uniform",
            "data": {"queries": 96, "dense_per_query": 3, "min_dense": 64, "allocator": {"name": "area", "min_per_part": 8},
                     "max_parts": 8, "frac_tau": None, "contact_min_queries": 3, "canonical": "none"}}
    point = tmp_path / "point"
    point.mkdir()
    save_weights(point / "model.safetensors", build_model(model_cfg, registry), meta)
    registrar = {"name": "fracture_match", "random_rotations": 8, "twists": 4, "region_rotations": 32, "assembly": {"name": "greedy", "starts": 1},
                 "contact_threshold": 0.0}
    ev = {"sampler": {"name": "euler", "steps": 2}, "flow_check": True, "registrar": registrar}
    (point / "resolved.yaml").write_text(yaml.safe_dump({"recipe": {"eval": ev}}))
    reports = {}
    for flag in ([], ["--no-flow-check"], ["--no-flow-check", "--flow-seeds"]):
        out = tmp_path / f"result{len(flag)}"
        assert main(["assemble", str(inst), "--run", str(point), "--out", str(out), *flag]) == 0
        reports[len(flag)] = json.loads((out / "report.json").read_text())
    checked, plain, seeded = reports[0], reports[1], reports[2]
    assert "from_flow" not in plain["registration"] and isinstance(seeded["registration"]["from_flow"], list)
    assert seeded["settings"]["flow_seeds"] is True and seeded["settings_from"]["flags"] == ["--no-flow-check", "--flow-seeds"]
    assert checked["flow_check"] is True and len(checked["flow_error"]) == 3 and checked["flow_error"][checked["fragment_order"].index(checked["anchor"])] == 0.0
    assert plain["flow_check"] is False and "flow_error" not in plain
    assert checked["settings_from"] == {"source": str(point / "resolved.yaml"), "flags": []}
    assert plain["settings_from"]["flags"] == ["--no-flow-check"] and plain["settings"]["registrar"] == registrar
