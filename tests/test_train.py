"""Training: checkpoints resume bit-identically, DDP over 2 gloo processes matches 1 process with
the combined batch, the schedule follows the paper."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from sare import stages
from sare.config import load_recipe
from sare.train.settings import TrainSettings
from sare.train.trainer import Trainer, learning_rate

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
]


@pytest.fixture(scope="module")
def data_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("data") / "ds"
    stages.data_stage(load_recipe(ROOT / "recipes" / "quickstart.yaml", [*TINY, f"data.root={root}"]))
    return root


def recipe(data_root: Path, *extra: str):
    return load_recipe(ROOT / "recipes" / "quickstart.yaml", [*TINY, f"data.root={data_root}", *extra])


def test_schedule_is_constant_then_cosine_to_min_lr():
    s = TrainSettings(lr=1e-4, min_lr=1e-5, constant_fraction=0.5)
    assert learning_rate(0, 100, s) == learning_rate(49, 100, s) == 1e-4
    assert learning_rate(75, 100, s) == pytest.approx(1e-5 + 0.5 * 9e-5 * (1 + 0))
    assert learning_rate(100, 100, s) == pytest.approx(1e-5)


def test_resume_after_interruption_equals_uninterrupted_run(data_root, tmp_path, monkeypatch):
    full = load_file(str(stages.train_stage(recipe(data_root), tmp_path / "full", progress=False)))
    real = Trainer.train_step

    def crash_at_4(self, step):
        if step == 4:
            raise KeyboardInterrupt
        return real(self, step)

    monkeypatch.setattr(Trainer, "train_step", crash_at_4)
    with pytest.raises(KeyboardInterrupt):
        stages.train_stage(recipe(data_root), tmp_path / "resumed", progress=False)
    assert (tmp_path / "resumed" / "checkpoint" / "state.json").is_file()
    assert not (tmp_path / "resumed" / "train_done.json").exists()
    monkeypatch.setattr(Trainer, "train_step", real)
    resumed = load_file(str(stages.train_stage(recipe(data_root), tmp_path / "resumed", progress=False)))
    assert full.keys() == resumed.keys()
    assert all(torch.equal(full[k], resumed[k]) for k in full), "resume must be bit-identical"
    rows = (tmp_path / "resumed" / "metrics.csv").read_text().splitlines()
    assert [r.split(",")[-2] for r in rows[1:]] == [str(i) for i in range(1, 7)]


def test_ddp_two_processes_match_one_process_with_combined_batch(data_root, tmp_path):
    single = load_file(str(stages.train_stage(recipe(data_root), tmp_path / "single", progress=False)))
    # run.train_processes spawns the workers with torchrun's environment (RANK, WORLD_SIZE, ...)
    stages.train_stage(recipe(data_root, "run.train_processes=2"), tmp_path / "ddp", progress=False)
    ddp = load_file(str(tmp_path / "ddp" / "model.safetensors"))
    torch.manual_seed(0)  # train_stage seeds with run.seed = 0 before building the model
    initial = stages.build_model(recipe(data_root).model, stages.default_plugins().registry).state_dict()
    # Adam amplifies float summation-order differences on near-zero gradients: compare the
    # DDP-vs-single gap with how far training moved the parameters.
    gap = torch.cat([(single[k] - ddp[k]).abs().flatten() for k in single])
    moved = torch.cat([(single[k] - initial[k]).abs().flatten() for k in single])
    assert gap.max() < 1e-4 and gap.mean() < 1e-3 * moved.mean(), (float(gap.max()), float(gap.mean()), float(moved.mean()))
