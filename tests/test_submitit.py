"""The ``submitit`` launcher runs a real two-point sweep through submitit's local executor (its
submission, pickling and result path, as on Slurm, with subprocesses instead of sbatch)."""

from __future__ import annotations

import json

import pytest

from sare import stages
from sare.config import load_recipe
from sare.errors import ConfigError
from sare.plugins import load_plugins
from sare.sweep import run

pytest.importorskip("submitit")
from test_train import ROOT, TINY  # noqa: E402


def test_two_point_sweep_through_the_local_executor(tmp_path):
    data = tmp_path / "data"
    logs = tmp_path / "submitit"
    overrides = [*TINY, f"data.root={data}", f"run.out={tmp_path / 'runs'}", "run.name=lr", "eval.sampler={name: euler, steps: 2}", "eval.registrar=null",
                 f"run.launcher={{name: submitit, cluster: local, folder: '{logs}/%j', timeout_min: 10}}", "run.jobs=2"]
    sweep_dir = run(ROOT / "recipes" / "quickstart.yaml", overrides, multi=["train.lr=0.001,0.002"], plugins=load_plugins())
    points = json.loads((sweep_dir / "sweep.json").read_text())["points"]
    assert [p["overrides"] for p in points] == [{"train.lr": 0.001}, {"train.lr": 0.002}]
    for p in points:  # each point trained and evaluated in its own submitit job
        summary = json.loads((sweep_dir / p["label"] / "summary.json").read_text())
        assert summary["overall"]["n"] > 0 and 0 <= summary["overall"]["PA"] <= 1
        assert (sweep_dir.parent / "_train" / p["train_key"] / "train_done.json").is_file()
    # two training jobs, then two evaluation jobs, each with its submitit pickle and log
    assert len(list(logs.glob("*/*_result.pkl"))) == 4
    outputs = [p.read_text() for p in logs.glob("*/*_log.out")]
    assert sum("step 6/6" in out and "ETA 0:00:00" in out for out in outputs) == 2, "each training job logs its progress (jobs=2)"
    assert "results.md" in {f.name for f in sweep_dir.iterdir()}


def test_unknown_cluster_is_one_line(tmp_path):
    recipe = load_recipe(ROOT / "recipes" / "quickstart.yaml", ["run.launcher={name: submitit, cluster: slrum}"])
    with pytest.raises(ConfigError, match="run.launcher.cluster: 'slrum' is not one of slurm, local, debug"):
        load_plugins().registry.build("launcher", stages.container(recipe.run.launcher), key="run.launcher", jobs=2)


def test_slurm_parameters_reach_the_sbatch_script(tmp_path, monkeypatch):
    """What sbatch would receive for a DDP training job: one task with the node's GPUs."""
    from submitit.slurm.slurm import SlurmExecutor

    monkeypatch.setattr(SlurmExecutor, "affinity", classmethod(lambda cls: 1))  # as if srun were on the PATH
    launcher = load_plugins().registry.build(
        "launcher", {"name": "submitit", "cluster": "slurm", "folder": str(tmp_path / "%j"), "partition": "gpu", "gpus_per_node": 4,
                     "cpus_per_task": 32, "timeout_min": 600, "setup": ["source .venv/bin/activate"], "slurm": {"account": "lab"}},
        key="run.launcher", jobs=3)
    script = launcher.executor()._executor._make_submission_file_text("python job.py", "0")
    for line in ("#SBATCH --partition=gpu", "#SBATCH --gpus-per-node=4", "#SBATCH --cpus-per-task=32", "#SBATCH --ntasks-per-node=1",
                 "#SBATCH --nodes=1", "#SBATCH --time=600", "#SBATCH --account=lab", "source .venv/bin/activate"):
        assert line in script, line


def test_docs_slurm_example_is_a_valid_six_point_sweep(tmp_path):
    from sare.sweep_points import expand

    text = (ROOT / "docs" / "recipes.md").read_text()
    block = text.split("**Slurm sweeps**", 1)[1].split("```yaml\n", 1)[1].split("```", 1)[0]
    path = tmp_path / "ablation_layer_slurm.yaml"
    path.write_text(block)
    recipe = load_recipe(path)
    assert [int(p.recipe.model.head_layer) for p in expand(recipe, [])] == [1, 2, 3, 4, 5, 6]
    assert int(recipe.run.train_processes) == 4 and int(recipe.train.batch_size) % 4 == 0
    launcher = load_plugins().registry.build("launcher", stages.container(recipe.run.launcher), key="run.launcher", jobs=int(recipe.run.jobs))
    assert launcher.parameters["gpus_per_node"] == recipe.run.train_processes and launcher.parameters["slurm_array_parallelism"] == 6
