"""``sare run`` / ``sare config`` / ``sare report`` in-process: one-line errors (exit 2), overrides."""

from __future__ import annotations

import json

import yaml

from sare import stages
from sare.cli.main import main


def one_line_error(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err and len(err.splitlines()) == 1, err
    return err


def test_missing_recipe_exits_2_with_one_line(capsys):
    assert main(["run", "recipes/nope.yaml"]) == 2
    err = one_line_error(capsys)
    assert err.startswith("sare: error: recipe not found:") and "nope.yaml" in err and "quickstart.yaml" in err


def test_unknown_encoder_fails_validation_before_any_stage(tmp_path, capsys, monkeypatch):
    called = []
    monkeypatch.setattr(stages, "data_stage", lambda *a, **k: called.append("data"))
    recipe = tmp_path / "typo.yaml"
    recipe.write_text(f"base: quickstart.yaml\nrun: {{out: {tmp_path}}}\nmodel:\n  encoder: {{name: shapevea}}\n")
    for extra in ([], ["--dry-run"]):
        assert main(["run", str(recipe), *extra]) == 2
        err = one_line_error(capsys)
        assert "unknown encoder 'shapevea' at 'model.encoder.name'" in err and "Did you mean 'shapevae'?" in err
    assert called == []


def test_unknown_recipe_key_names_key_and_fix(capsys):
    assert main(["config", "recipes/quickstart.yaml", "train.lrr=1"]) == 2
    err = one_line_error(capsys)
    assert "train.lrr" in err and "Did you mean 'lr'?" in err


def test_config_prints_the_resolved_recipe_with_overrides(capsys):
    assert main(["config", "recipes/ablation_layer.yaml", "train.lr=0.25", "model.heads=[contact]", "eval.registrar_labels=predicted_contact"]) == 0
    doc = yaml.safe_load(capsys.readouterr().out)
    assert doc["train"]["lr"] == 0.25 and doc["model"]["heads"] == ["contact"]
    assert doc["train"]["max_steps"] == 2400  # the recipe's own, over the quickstart's 1200
    assert doc["train"]["batch_size"] == 8 and doc["data"]["queries"] == 128  # both inherited from quickstart.yaml
    assert doc["sweep"] == {"model.head_layer": [1, 2, 3, 4]}


def test_dry_run_lists_points_from_recipe_and_multi(tmp_path, capsys):
    assert main(["run", "recipes/ablation_layer.yaml", f"run.out={tmp_path}", "--dry-run", "-m", "run.seed=0,1"]) == 0
    out = capsys.readouterr().out
    for label in ("head_layer=1,seed=0", "head_layer=4,seed=1"):
        assert label in out
    assert "8 points, 8 trainings" in " ".join(out.split())  # the console may wrap the line
    assert not (tmp_path / "ablation_layer").exists()


def test_eval_only_sweep_shares_one_training(tmp_path, capsys):
    """ablation_heads: five evaluations of one checkpoint, labelled by what each sets."""
    assert main(["run", "recipes/ablation_heads.yaml", f"run.out={tmp_path}", "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "5 points, 1 trainings" in out
    assert "registrar_labels=predicted_contact" in out


def test_bad_jobs_is_an_argparse_error(capsys):
    try:
        main(["run", "recipes/quickstart.yaml", "--jobs", "0"])
    except SystemExit as exc:
        assert exc.code == 2
    assert "--jobs must be >= 1" in capsys.readouterr().err


def test_report_rebuilds_table_and_plots(tmp_path, capsys):
    point = tmp_path / "run" / "default"
    point.mkdir(parents=True)
    (point / "resolved.yaml").write_text("recipe: {run: {name: r}}\n")
    group = {"n": 2, "PA": 0.5, "CD": 0.001, "RMSE_R": 3.0, "RMSE_T": 0.02}
    (point / "summary.json").write_text(json.dumps({"protocol": "garf", "overall": group, "buckets": {"K 2-20": group},
                                                    "time_per_object": 0.1, "parameters": 10}))
    assert main(["report", str(tmp_path / "run")]) == 0
    assert "50.00" in capsys.readouterr().out
    assert (tmp_path / "run" / "results.csv").is_file() and (tmp_path / "run" / "pa_by_bucket.png").is_file()
    assert main(["report", str(tmp_path / "nowhere")]) == 2
    assert "run directory not found" in one_line_error(capsys)
