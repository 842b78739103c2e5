"""One set of inference settings from a run's point to ``sare assemble --run``: a sweep over the
eval settings shares one training, and each point's fragments are assembled as it was evaluated."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from sare.cli.main import main
from sare.errors import ConfigError
from sare.settings import InferenceSettings

ROOT = Path(__file__).resolve().parents[1]
REGISTRAR = {"name": "fracture_match", "random_rotations": 8, "twists": 4, "region_rotations": 32, "assembly": {"name": "greedy", "starts": 1},
             "contact_threshold": 0.0}


@pytest.fixture(scope="module")
def swept(tmp_path_factory) -> Path:
    """A tiny training evaluated twice: ``fracture_match`` told no labels under bf16, and flow only."""
    tmp = tmp_path_factory.mktemp("swept")
    recipe = tmp / "two.yaml"
    recipe.write_text(f"""base: {ROOT / 'recipes' / 'quickstart.yaml'}
run: {{name: two, out: {tmp / 'runs'}, threads: 1}}
data:
  root: {tmp / 'data'}
  generate: {{objects: 4, pieces: 2-3, fractures: 1, seed: 0, subset: everyday, fracturer: {{name: planar}}}}
  queries: 48
  allocator: {{name: area, min_per_part: 8}}
  max_eval_objects: 1
model:
  encoder: {{name: shapevae, width: 32, heads: 2, num_layers: 1, embed_dim: 16, num_freqs: 4, frozen: false, checkpoint: null}}
  backbone: {{name: dit, width: 32, num_layers: 2, heads: 2, ff_mult: 2, time_dim: 32, fourier_freqs: 4}}
  head_layer: 1
  surface_head: null
train: {{max_steps: 4, batch_size: 2, checkpoint_every: 4, loggers: []}}
eval:
  sampler: {{name: euler, steps: 2, rigid_projection: true}}
  workers: 1
  flow_check: false
sweep:
  eval:
    - {{registrar: {json.dumps(REGISTRAR)}, registrar_labels: none, precision: bf16}}
    - {{registrar: null}}
""")
    assert main(["run", str(recipe)]) == 0
    return tmp / "runs" / "two"


def scrambled_instance(swept: Path, out: Path) -> Path:
    from sare.data.scramble import scramble_fracture

    fracture = next((swept.parent.parent / "data").glob("everyday/*/*/fractured_0"))
    scramble_fracture(fracture, out, seed=1)
    return out


def test_assemble_run_uses_each_sweep_points_eval_settings(swept, tmp_path, monkeypatch):
    points = sorted(p for p in swept.iterdir() if (p / "resolved.yaml").is_file())
    assert len(points) == 2
    registered = next(p for p in points if "fracture_match" in p.name)
    flow_only = next(p for p in points if p is not registered)
    # both points evaluated the one training: the checkpoint alone cannot tell them apart
    assert (registered / "model.safetensors").read_bytes() == (flow_only / "model.safetensors").read_bytes()
    inst = scrambled_instance(swept, tmp_path / "inst")

    import sare.inference as inference

    precisions: list[str] = []
    real_autocast = inference.autocast
    monkeypatch.setattr(inference, "autocast", lambda precision, device: precisions.append(precision) or real_autocast(precision, device))

    reports = {}
    for point in (registered, flow_only):
        out = tmp_path / point.name
        assert main(["assemble", str(inst), "--run", str(point), "--out", str(out)]) == 0
        reports[point] = json.loads((out / "report.json").read_text())
    reg, flow = reports[registered], reports[flow_only]
    assert reg["registrar"] == "fracture_match" and reg["settings"]["registrar"] == REGISTRAR and "registration" in reg
    assert flow["registrar"] is None and "registration" not in flow
    assert reg["settings_from"] == {"source": str(registered / "resolved.yaml"), "flags": []}
    # registrar_labels and precision round-trip: stored in the point, used by the pipeline
    assert reg["settings"]["registrar_labels"] == "none" and reg["settings"]["precision"] == "bf16"
    assert flow["settings"]["registrar_labels"] == "predicted" and flow["settings"]["precision"] == "fp32"
    assert precisions == ["bf16", "fp32"]
    edges = reg["registration"]["edges"]
    assert edges and all(e["contact_prob"] == 1.0 for e in edges)  # labels `none`: every pair may touch

    # a checkpoint alone runs with the recipe defaults, and says so
    out = tmp_path / "alone"
    with pytest.warns(UserWarning, match=re.escape(f"recipe defaults; --run {registered} uses the settings it was evaluated with")):
        assert main(["assemble", str(inst), "--checkpoint", str(registered / "model.safetensors"), "--out", str(out), "--steps", "2"]) == 0
    alone = json.loads((out / "report.json").read_text())
    assert alone["registrar"] is None and alone["settings"]["sampler"] == {"name": "euler", "steps": 2}
    assert alone["settings_from"] == {"source": "recipe defaults (sare.settings.InferenceSettings)", "flags": ["--steps"]}

    # flags lie over the point's settings
    out = tmp_path / "over"
    assert main(["assemble", str(inst), "--run", str(registered), "--out", str(out), "--no-registrar"]) == 0
    over = json.loads((out / "report.json").read_text())
    assert over["registrar"] is None and over["settings"]["precision"] == "bf16" and over["settings_from"]["flags"] == ["--no-registrar"]
    poses = {f["name"]: np.array(f["transform"]) for f in json.loads((out / "poses.json").read_text())["fragments"]}
    assert all(T.shape == (4, 4) for T in poses.values())


def test_settings_from_a_resolved_section_name_the_file_and_key():
    settings = InferenceSettings.from_section({"registrar_labels": "oracle", "precision": "bf16"}, "p/resolved.yaml")
    assert (settings.registrar_labels, settings.precision, settings.samples) == ("oracle", "bf16", 1)
    with pytest.raises(ConfigError, match=r"p/resolved.yaml: unknown key 'eval.registar'.*Did you mean 'registrar'"):
        InferenceSettings.from_section({"registar": None}, "p/resolved.yaml")
    with pytest.raises(ConfigError, match=r"p/resolved.yaml: .*'eval.samples' must be >= 1"):
        InferenceSettings.from_section({"samples": 0}, "p/resolved.yaml")


def test_assemble_needs_a_run_or_a_checkpoint(tmp_path, capsys):
    assert main(["assemble", str(tmp_path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "--run POINT_DIR or --checkpoint" in err and err.count("\n") == 1
    assert main(["assemble", str(tmp_path), "--run", str(tmp_path), "--out", str(tmp_path / "o")]) == 2
    assert "no resolved.yaml" in capsys.readouterr().err
