"""Training: checkpoints resume bit-identically (validation and best checkpoint included), DDP
over 2 gloo processes and gradient accumulation match 1 process with the combined batch, the
schedule follows the paper, progress lines reach a non-terminal stdout."""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from sare import stages
from sare.config import load_recipe
from sare.errors import ConfigError
from sare.plugins import load_plugins
from sare.settings import TrainSettings
from sare.train.trainer import Trainer, learning_rate, progress_line

ROOT = Path(__file__).resolve().parents[1]
TINY = [
    "model.encoder={name: shapevae, width: 32, heads: 2, num_layers: 1, embed_dim: 16, num_freqs: 4, frozen: false, checkpoint: null}",
    "model.backbone={name: dit, width: 32, num_layers: 2, heads: 2, ff_mult: 2, time_dim: 32, fourier_freqs: 4}",
    "model.head_layer=1",
    "data.queries=48",
    "data.allocator={name: area, min_per_part: 8}",
    "data.generate={objects: 5, pieces: 2-3, fractures: 1, seed: 0, subset: everyday, fracturer: {name: planar}}",
    "train.max_steps=6",
    "train.batch_size=4",
    "train.lr=1e-3",
    "train.log_every=1",
    "train.checkpoint_every=3",
    "run.threads=1",
    "model.surface_head={name: descriptor_mlp, points: 300, steps: 30}",
]


@pytest.fixture(scope="module")
def data_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("data") / "ds"
    stages.data_stage(load_recipe(ROOT / "recipes" / "quickstart.yaml", [*TINY, f"data.root={root}"]), load_plugins().registry)
    return root


def recipe(data_root: Path, *extra: str):
    return load_recipe(ROOT / "recipes" / "quickstart.yaml", [*TINY, f"data.root={data_root}", *extra])


def test_schedule_is_constant_then_cosine_to_min_lr():
    s = TrainSettings(lr=1e-4, min_lr=1e-5, constant_fraction=0.5)
    assert learning_rate(0, 100, s) == learning_rate(49, 100, s) == 1e-4
    assert learning_rate(75, 100, s) == pytest.approx(1e-5 + 0.5 * 9e-5 * (1 + 0))
    assert learning_rate(100, 100, s) == pytest.approx(1e-5)


def test_resume_after_interruption_equals_uninterrupted_run(data_root, tmp_path, monkeypatch):
    full = load_file(str(stages.train_stage(recipe(data_root), tmp_path / "full", load_plugins(), progress=False)))
    real = Trainer.train_step

    def crash_at_4(self, step):
        if step == 4:
            raise KeyboardInterrupt
        return real(self, step)

    monkeypatch.setattr(Trainer, "train_step", crash_at_4)
    with pytest.raises(KeyboardInterrupt):
        stages.train_stage(recipe(data_root), tmp_path / "resumed", load_plugins(), progress=False)
    assert (tmp_path / "resumed" / "checkpoint" / "state.json").is_file()
    assert not (tmp_path / "resumed" / "train_done.json").exists()
    monkeypatch.setattr(Trainer, "train_step", real)
    resumed = load_file(str(stages.train_stage(recipe(data_root), tmp_path / "resumed", load_plugins(), progress=False)))
    assert full.keys() == resumed.keys()
    assert all(torch.equal(full[k], resumed[k]) for k in full), "resume must be bit-identical"
    assert [r["step"] for r in read_csv(tmp_path / "resumed" / "metrics.csv")] == [str(i) for i in range(1, 7)]
    times = [float(r["time"]) for r in read_csv(tmp_path / "resumed" / "metrics.csv")]
    assert times == sorted(times) and times[0] > 0, "the time column continues across the resume"


def read_csv(path: Path, drop: tuple[str, ...] = ()) -> list[dict[str, str]]:
    with path.open() as fh:
        return [{k: v for k, v in row.items() if k not in drop} for row in csv.DictReader(fh)]


def interrupted_then_resumed(rec, directory: Path, monkeypatch, at: int) -> Path:
    real = Trainer.train_step

    def crash(self, step):
        if step == at:
            raise KeyboardInterrupt
        return real(self, step)

    with monkeypatch.context() as patch:
        patch.setattr(Trainer, "train_step", crash)
        with pytest.raises(KeyboardInterrupt):
            stages.train_stage(rec, directory, load_plugins(), progress=False)
    assert not (directory / "train_done.json").exists()
    return stages.train_stage(rec, directory, load_plugins(), progress=False)


def test_resume_is_bit_identical_with_validation_and_best_checkpoint(data_root, tmp_path, monkeypatch):
    # validation at 2, 4, 6; checkpoints at 3 and 6; the crash at step 4 falls between them
    rec = recipe(data_root, "train.val_every=2", "train.val_objects=2", "train.best_metric=flow", "eval.sampler={name: euler, steps: 2}")
    full = load_file(str(stages.train_stage(rec, tmp_path / "full", load_plugins(), progress=False)))
    resumed = load_file(str(interrupted_then_resumed(rec, tmp_path / "resumed", monkeypatch, at=4)))
    assert all(torch.equal(full[k], resumed[k]) for k in full), "resume must be bit-identical"
    best = [load_file(str(tmp_path / d / "best.safetensors")) for d in ("full", "resumed")]
    assert all(torch.equal(best[0][k], best[1][k]) for k in full)
    assert json.loads((tmp_path / "full" / "best.json").read_text()) == json.loads((tmp_path / "resumed" / "best.json").read_text())
    val = read_csv(tmp_path / "full" / "val_metrics.csv")
    assert val == read_csv(tmp_path / "resumed" / "val_metrics.csv") and [r["step"] for r in val] == ["2", "4", "6"]
    assert read_csv(tmp_path / "full" / "metrics.csv", drop=("time",)) == read_csv(tmp_path / "resumed" / "metrics.csv", drop=("time",))
    # best.json names the validation with the lowest flow loss, and best.safetensors holds its weights
    chosen = json.loads((tmp_path / "full" / "best.json").read_text())
    lowest = min(val, key=lambda r: float(r["flow"]))
    assert chosen["step"] == int(lowest["step"]) and chosen["metric"] == "flow" and chosen["mode"] == "min"
    if chosen["step"] == 6:
        assert all(torch.equal(best[0][k], full[k]) for k in full)
    assert {"PA", "CD", "loss", "flow", "fracture", "contact"} <= set(val[0])
    assert (tmp_path / "full" / "learning_curve.png").stat().st_size > 0


def assert_same_training(single: dict[str, torch.Tensor], other: dict[str, torch.Tensor], data_root: Path) -> None:
    torch.manual_seed(0)  # train_stage seeds with run.seed = 0 before building the model
    initial = stages.build_model(recipe(data_root).model, load_plugins().registry).state_dict()
    # Adam amplifies float summation-order differences on near-zero gradients: compare the
    # gap with how far training moved the parameters.
    gap = torch.cat([(single[k] - other[k]).abs().flatten() for k in single])
    moved = torch.cat([(single[k] - initial[k]).abs().flatten() for k in single])
    assert gap.max() < 1e-4 and gap.mean() < 1e-3 * moved.mean(), (float(gap.max()), float(gap.mean()), float(moved.mean()))


def test_ddp_two_processes_match_one_process_with_combined_batch(data_root, tmp_path):
    single = load_file(str(stages.train_stage(recipe(data_root), tmp_path / "single", load_plugins(), progress=False)))
    # run.train_processes spawns the workers with torchrun's environment (RANK, WORLD_SIZE, ...)
    stages.train_stage(recipe(data_root, "run.train_processes=2"), tmp_path / "ddp", load_plugins(), progress=False)
    assert_same_training(single, load_file(str(tmp_path / "ddp" / "model.safetensors")), data_root)


def test_gradient_accumulation_matches_one_step_with_the_combined_batch(data_root, tmp_path):
    single = load_file(str(stages.train_stage(recipe(data_root), tmp_path / "single", load_plugins(), progress=False)))
    # batch 4 in micro-batches of 1 object; then 2 DDP processes x 2 micro-batches (no_sync path)
    for name, extra in (("acc4", ["train.accumulate=4"]), ("ddp_acc2", ["train.accumulate=2", "run.train_processes=2"])):
        stages.train_stage(recipe(data_root, *extra), tmp_path / name, load_plugins(), progress=False)
        assert_same_training(single, load_file(str(tmp_path / name / "model.safetensors")), data_root)
    # the logged loss of a step is the combined batch's: the same as without accumulation
    one, four = (read_csv(tmp_path / d / "metrics.csv") for d in ("single", "acc4"))
    assert float(one[0]["loss"]) == pytest.approx(float(four[0]["loss"]), rel=1e-5)
    with pytest.raises(ConfigError, match="train.accumulate 3"):
        stages.train_stage(recipe(data_root, "train.accumulate=3"), tmp_path / "bad", load_plugins(), progress=False)


def test_progress_lines_when_stdout_is_not_a_terminal(data_root, tmp_path, capsys):
    stages.train_stage(recipe(data_root, "train.progress_seconds=0"), tmp_path / "run", load_plugins(), progress=True)
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith("step ")]
    assert [int(line.split()[1].split("/")[0]) for line in lines] == list(range(1, 7))
    for line in lines:
        assert re.search(r"^step \d+/6  \S+ step/s  ETA \d+:\d\d:\d\d  loss \S+  flow \S+  fracture \S+  contact \S+$", line), line
        assert re.search(r"ETA \d+:\d\d:\d\d ", line[:80]), "the ETA must be whole within 80 columns"
    assert lines[-1].split("ETA ")[1].startswith("0:00:00")


def test_progress_line_keeps_the_eta_within_80_columns_at_any_size():
    row = {"loss": 1.23456789e-3, "flow": 0.123456, "fracture": 0.654321, "contact": 12.345678}
    line = progress_line(1, 10**7, 1e-3, row)
    assert line.startswith("step 1/10000000  0.001 step/s  ETA 115740 days, 17:30:00  loss 0.001235")  # 9 999 999 000 s
    assert len(line.split("  loss")[0]) <= 80
