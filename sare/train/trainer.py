"""The training loop: AdamW, constant-then-cosine schedule, gradient clipping, CSV metrics,
atomic checkpoints, bit-identical resume and DistributedDataParallel (``torchrun``).

Determinism: the data order of epoch e, the poses of each object and the noise/time-step of
each object at step s are derived from ``(seed, e)`` / ``(seed, s, object)``; nothing depends on
RNG state carried between steps, so a resumed run replays exactly, and a global batch split
over W processes sees the same samples and noise as one process.
"""

from __future__ import annotations

import csv
import math
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from sare.data.dataset import FragmentDataset, object_rng
from sare.data.preprocess import collate
from sare.model.sare_gen import SAReGen
from sare.train.checkpoint import atomic_write_text, load_training, save_training, save_weights
from sare.train.settings import TrainSettings


def learning_rate(step: int, total: int, s: TrainSettings) -> float:
    """Paper schedule: constant for ``constant_fraction`` of the steps, then cosine to ``min_lr``."""
    start = int(total * s.constant_fraction)
    if step < start or total <= start:
        return s.lr
    progress = (step - start) / max(1, total - start)
    return s.min_lr + 0.5 * (s.lr - s.min_lr) * (1 + math.cos(math.pi * min(1.0, progress)))


def step_noise(batch_counts: list[int], indices: list[int], seed: int, step: int, model: SAReGen) -> tuple[torch.Tensor, torch.Tensor]:
    """Noise (N, 3) and time-steps (B,) for the objects of one step, each from its own seed."""
    noise, ts = [], []
    for count, index in zip(batch_counts, indices):
        g = torch.Generator().manual_seed(int(object_rng(seed, 3, step, index).integers(2**62)))
        ts.append(model.sample_t(1, g, torch.device("cpu")))
        noise.append(torch.randn(count, 3, generator=g))
    return torch.cat(noise), torch.cat(ts)


def _dist() -> tuple[int, int]:
    if int(os.environ.get("WORLD_SIZE", "1")) > 1:
        import torch.distributed as dist

        if not dist.is_initialized():
            dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


class Trainer:
    def __init__(self, model: SAReGen, dataset: FragmentDataset, settings: TrainSettings, run_dir: Path, meta: dict[str, Any], device: torch.device, seed: int = 0, progress: bool = True):
        self.model, self.dataset, self.s, self.run_dir, self.meta, self.seed = model, dataset, settings, run_dir, meta, seed
        self.device, self.progress = device, progress
        self.rank, self.world = _dist()
        if settings.batch_size % self.world:
            raise ValueError(f"train.batch_size {settings.batch_size} is not divisible by {self.world} processes")
        model.to(device)
        params = [p for p in model.parameters() if p.requires_grad]
        self.optimizer = torch.optim.AdamW(params, lr=settings.lr, weight_decay=settings.weight_decay)
        self.steps_per_epoch = max(1, len(dataset) // settings.batch_size)
        self.total = settings.max_steps or settings.epochs * self.steps_per_epoch
        self.net: nn.Module = model
        if self.world > 1:
            self.net = nn.parallel.DistributedDataParallel(model, device_ids=[device.index] if device.type == "cuda" else None)

    @property
    def checkpoint_dir(self) -> Path:
        return self.run_dir / "checkpoint"

    def batch_indices(self, step: int) -> list[int]:
        epoch, within = divmod(step, self.steps_per_epoch)
        order = object_rng(self.seed, 4, epoch).permutation(len(self.dataset))
        chunk = order[within * self.s.batch_size : (within + 1) * self.s.batch_size].tolist()
        per = len(chunk) // self.world
        return chunk[self.rank * per : (self.rank + 1) * per]

    def train_step(self, step: int) -> dict[str, float]:
        epoch = step // self.steps_per_epoch
        indices = self.batch_indices(step)
        samples = [self.dataset.get(i, epoch) for i in indices]
        batch = collate(samples).to(self.device)
        noise, t = step_noise([int(s.counts.sum()) for s in samples], indices, self.seed, step, self.model)
        lr = learning_rate(step, self.total, self.s)
        for group in self.optimizer.param_groups:
            group["lr"] = lr
        self.model.train()
        terms = self.net(batch, noise.to(self.device), t.to(self.device))
        self.optimizer.zero_grad(set_to_none=True)
        terms["loss"].backward()
        grad = torch.nn.utils.clip_grad_norm_(self.model.parameters(), self.s.grad_clip)
        self.optimizer.step()
        return {"lr": lr, "grad_norm": float(grad), **{k: float(v.detach()) for k, v in terms.items()}}

    def run(self, resume: bool = True) -> Path:
        start = 0
        if resume and (self.checkpoint_dir / "state.json").is_file():
            start = int(load_training(self.checkpoint_dir, self.model, self.optimizer)["step"])
        log_path = self.run_dir / "metrics.csv"
        begun = time.time()
        with _Progress(self.progress and self.rank == 0, self.total, start) as bar:
            step = start
            while step < self.total:
                row = self.train_step(step)
                step += 1
                row["step"], row["time"] = step, round(time.time() - begun, 3)
                if self.rank == 0 and (step % self.s.log_every == 0 or step == self.total):
                    _append_csv(log_path, row, truncate_after=start if step - start <= self.s.log_every else None)
                bar.update(step, row)
                if self.rank == 0 and (step % self.s.checkpoint_every == 0 or step == self.total):
                    self.save(step)
                if self.s.max_minutes and (time.time() - begun) > 60 * self.s.max_minutes:
                    if self.rank == 0:
                        self.save(step)
                    break
        final = self.run_dir / "model.safetensors"
        if self.rank == 0 and step >= self.total:
            save_weights(final, self.model, self.meta)
            atomic_write_text(self.run_dir / "train_done.json", f'{{"steps": {step}}}\n')
        return final

    def save(self, step: int) -> None:
        save_training(self.checkpoint_dir, self.model, self.optimizer, {"step": step, "total": self.total}, self.meta)


def _append_csv(path: Path, row: dict[str, Any], truncate_after: int | None) -> None:
    """Append a metrics row; on the first row after a resume, drop rows past the checkpoint."""
    rows: list[dict[str, str]] = []
    if path.is_file():
        with path.open() as fh:
            rows = list(csv.DictReader(fh))
        if truncate_after is not None:
            rows = [r for r in rows if int(r["step"]) <= truncate_after]
    keys = list(rows[0].keys()) if rows else list(row.keys())
    rows.append({k: f"{row[k]:.6g}" if isinstance(row.get(k), float) else str(row.get(k, "")) for k in keys})
    text = ",".join(keys) + "\n" + "".join(",".join(r.get(k, "") for k in keys) + "\n" for r in rows)
    atomic_write_text(path, text)


class _Progress:
    def __init__(self, enabled: bool, total: int, start: int):
        self.enabled, self.total, self.start = enabled, total, start

    def __enter__(self) -> _Progress:
        if self.enabled:
            from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

            self.bar = Progress(TextColumn("train"), BarColumn(), TextColumn("{task.completed}/{task.total}"), TimeElapsedColumn(), TimeRemainingColumn(), TextColumn("{task.description}"),
                                refresh_per_second=1)  # rendering holds the GIL: 10 Hz cost a 1-thread CPU run ~25 %
            self.bar.start()
            self.task = self.bar.add_task("", total=self.total, completed=self.start)
        return self

    def update(self, step: int, row: dict[str, Any]) -> None:
        if self.enabled:
            terms = " ".join(f"{k}={row[k]:.4f}" for k in ("loss", "flow", "fracture", "contact") if k in row)
            self.bar.update(self.task, completed=step, description=terms)

    def __exit__(self, *exc: object) -> None:
        if self.enabled:
            self.bar.stop()


def seed_everything(seed: int) -> None:
    torch.manual_seed(seed)
    np.random.seed(seed)
    torch.use_deterministic_algorithms(True, warn_only=True)
