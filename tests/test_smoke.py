"""``sare run RECIPE --smoke`` runs every bundled recipe end to end (every sweep point: data, a
two-step training, an evaluation with a table), and a smoke sweep's trainings share the surface
head's fit. Several minutes on 2 cores in all: the slow job."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from sare.cli.main import main
from sare.config import RECIPES_DIR, load_recipe
from sare.plugins import load_plugins
from sare.smoke import FOLDER, SETTINGS, overrides

RECIPES = sorted(p.name for p in RECIPES_DIR.glob("*.yaml"))
#: transfer's real-object points read data/transfer_real (benchmarks/transfer_meshes.py downloads its meshes)
EXTRA = {"transfer.yaml": ["-m", "eval.root=null"]}


def test_the_profile_keeps_real_data_and_runs_apart_and_leaves_unused_parameters_alone():
    registry = load_plugins().registry
    recipe = load_recipe(RECIPES_DIR / "transfer.yaml", ["run.out=/tmp/x"])
    items = {k: json.loads(v) for k, v in (item.split("=", 1) for item in sum(overrides(recipe, registry), []))}
    assert items["run.out"] == f"/tmp/x/{FOLDER}"
    assert items["data.root"] == "/tmp/x/smoke/data/data/transfer/${data.generate.fracturer.name}_${data.generate.shapes.families}"
    assert items["eval.registrar.regroup"] == 0 and items["train.max_steps"] == SETTINGS["train.max_steps"]
    plain = load_recipe(RECIPES_DIR / "rpf_baseline.yaml")  # no registrar: none of its parameters
    assert not any(item.startswith("eval.registrar.") for item in sum(overrides(plain, registry), []))


@pytest.mark.slow
@pytest.mark.parametrize("name", RECIPES)
def test_every_recipe_runs_end_to_end_with_smoke(name, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["run", str(RECIPES_DIR / name), "--smoke", f"run.out={tmp_path / 'runs'}", *EXTRA.get(name, [])]) == 0
    recipe = load_recipe(RECIPES_DIR / name)
    sweep_dir = tmp_path / "runs" / FOLDER / str(recipe.run.name)
    points = json.loads((sweep_dir / "sweep.json").read_text())["points"]
    assert points and all((sweep_dir / p["label"] / "eval_done.json").is_file() for p in points)
    assert (sweep_dir / "results.md").is_file()
    assert not Path(tmp_path / "data").exists()  # the recipe's own data.root is untouched


@pytest.mark.slow
def test_trainings_of_a_sweep_share_the_surface_heads_fit(tmp_path, monkeypatch, capsys):
    """Two trainings that differ only in the flow model fit the surface head on the same samples:
    the second loads the first's fit (stored by its inputs) and ends with the same head."""
    from safetensors.torch import load_file

    monkeypatch.chdir(tmp_path)
    assert main(["run", str(RECIPES_DIR / "quickstart.yaml"), "--smoke", f"run.out={tmp_path / 'runs'}", "-m", "model.head_layer=1,2"]) == 0
    out = capsys.readouterr().out
    assert out.count("surface head fitted") == 1 and out.count("surface head loaded from") == 1
    trained = sorted((tmp_path / "runs" / FOLDER / "_train").glob("*/model.safetensors"))
    heads = [{k: v for k, v in load_file(str(path)).items() if k.startswith("surface_head.")} for path in trained]
    assert len(heads) == 2 and heads[0] and all((heads[0][k] == heads[1][k]).all() for k in heads[0])
    assert len(list((tmp_path / "runs" / FOLDER / "_surface").glob("*.safetensors"))) == 1
