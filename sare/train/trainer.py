"""The training loop: AdamW, constant-then-cosine schedule, gradient clipping, mixed precision
(:mod:`sare.precision`), gradient accumulation, validation with a best checkpoint, logger
components, atomic checkpoints, bit-identical resume and DistributedDataParallel (``torchrun``).

Determinism: the data order of epoch e, the poses of each object and the noise/time-step of
each object at step s are derived from ``(seed, e)`` / ``(seed, s, object)``; nothing depends on
RNG state carried between steps, so a resumed run replays exactly, and a global batch split
over W processes sees the same samples and noise as one process.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager, nullcontext
from dataclasses import asdict
from datetime import timedelta
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from sare.atomic import atomic_write_text
from sare.data.dataset import EPOCH_ORDER_STREAM, TRAIN_NOISE_STREAM, FragmentDataset, object_rng
from sare.data.sample import collate
from sare.errors import ConfigError, close_match
from sare.interfaces import Logger
from sare.model.checkpoint import save_weights
from sare.model.sare_gen import SAReGen
from sare.precision import autocast, check_precision, grad_scaler
from sare.settings import TrainSettings
from sare.train.checkpoint import load_training, save_training
from sare.train.surface import fit_surface_head, load_fit, store_fit
from sare.train.validation import Validator, best_mode, improves, metric_names

LOSS_TERMS = ("loss", "flow", "fracture", "contact")


def learning_rate(step: int, total: int, s: TrainSettings) -> float:
    """Paper schedule: constant for ``constant_fraction`` of the steps, then cosine to ``min_lr``."""
    start = int(total * s.constant_fraction)
    if step < start or total <= start:
        return s.lr
    progress = (step - start) / max(1, total - start)
    return s.min_lr + 0.5 * (s.lr - s.min_lr) * (1 + math.cos(math.pi * min(1.0, progress)))


def step_noise(batch_counts: list[int], indices: list[int], seed: int, step: int, model: SAReGen
               ) -> tuple[torch.Tensor, torch.Tensor, list[torch.Generator]]:
    """Noise (N, 3) and time-steps (B,) for the objects of one step, each from its own seed, and
    each object's generator afterwards (its fragment slots are drawn from it next)."""
    noise, ts, gens = [], [], []
    for count, index in zip(batch_counts, indices):
        g = torch.Generator().manual_seed(int(object_rng(seed, TRAIN_NOISE_STREAM, step, index).integers(2**62)))
        ts.append(model.sample_t(1, g, torch.device("cpu")))
        noise.append(torch.randn(count, 3, generator=g))
        gens.append(g)
    return torch.cat(noise), torch.cat(ts), gens


def _dist() -> tuple[int, int]:
    if int(os.environ.get("WORLD_SIZE", "1")) > 1:
        import torch.distributed as dist

        if not dist.is_initialized():
            dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


class Trainer:
    """Trains ``model`` on ``dataset`` into ``run_dir``.

    ``loggers`` receive every ``log_every``-th row and each validation (rank 0 only); with a
    ``validator`` and ``settings.val_every``, ``best.safetensors`` is kept beside the last
    weights (``best.json`` says which step and value).
    """

    def __init__(self, model: SAReGen, dataset: FragmentDataset, settings: TrainSettings, run_dir: Path, meta: dict[str, Any], device: torch.device, seed: int = 0,
                 progress: bool = True, loggers: Sequence[Logger] = (), validator: Validator | None = None, surface_cache: Path | None = None):
        self.model, self.dataset, self.settings, self.run_dir, self.meta, self.seed = model, dataset, settings, run_dir, meta, seed
        self.surface_cache = surface_cache  # where the surface head's fit is stored by its inputs (None: fitted here, not stored)
        self.device, self.progress, self.loggers, self.validator = device, progress, list(loggers), validator
        self.rank, self.world = _dist()
        check_precision(settings.precision, "train.precision")
        if settings.batch_size % (self.world * settings.accumulate):
            raise ConfigError(f"train.batch_size {settings.batch_size} is not divisible by {self.world} process(es) x train.accumulate {settings.accumulate}")
        self.best_mode = best_mode(settings.best_metric, settings.best_mode)
        if validator is not None and settings.best_metric not in metric_names(validator.protocol, model):
            names = metric_names(validator.protocol, model)
            raise ConfigError(f"train.best_metric: '{settings.best_metric}' is not a validation metric ({', '.join(names)}).{close_match(settings.best_metric, names)}")
        model.to(device)
        params = [p for p in model.parameters() if p.requires_grad]  # a surface head's are frozen: fitted on its own
        self.optimizer = torch.optim.AdamW(params, lr=settings.lr, weight_decay=settings.weight_decay)
        self.scaler = grad_scaler(settings.precision, device)
        self.steps_per_epoch = max(1, len(dataset) // settings.batch_size)
        self.total = settings.max_steps or settings.epochs * self.steps_per_epoch
        self.best: dict[str, Any] | None = None  # {"step", "metric", "value"} of best.safetensors
        self.net: nn.Module = model
        if self.world > 1:
            self.net = nn.parallel.DistributedDataParallel(model, device_ids=[device.index] if device.type == "cuda" else None)

    @property
    def checkpoint_dir(self) -> Path:
        return self.run_dir / "checkpoint"

    def batch_indices(self, step: int) -> list[int]:
        epoch, within = divmod(step, self.steps_per_epoch)
        order = object_rng(self.seed, EPOCH_ORDER_STREAM, epoch).permutation(len(self.dataset))
        chunk = order[within * self.settings.batch_size : (within + 1) * self.settings.batch_size].tolist()
        per = len(chunk) // self.world
        return chunk[self.rank * per : (self.rank + 1) * per]

    def train_step(self, step: int) -> dict[str, float]:
        """One optimizer step over this process's share of the batch, in ``accumulate`` micro-batches
        (each loss scaled by 1/accumulate, so the gradient is the combined batch's)."""
        epoch = step // self.steps_per_epoch
        indices = self.batch_indices(step)
        lr = learning_rate(step, self.total, self.settings)
        for group in self.optimizer.param_groups:
            group["lr"] = lr
        self.model.train()
        self.optimizer.zero_grad(set_to_none=True)
        parts = self.settings.accumulate
        size = len(indices) // parts
        sums: dict[str, float] = {}
        for i in range(parts):
            chunk = indices[i * size : (i + 1) * size]
            samples = [self.dataset.get(j, epoch) for j in chunk]
            batch = collate(samples).to(self.device)
            noise, t, gens = step_noise([int(s.counts.sum()) for s in samples], chunk, self.seed, step, self.model)
            if self.settings.slots == "drawn":
                batch = self.model.draw_slots(batch, gens)
            sync = self.net.no_sync() if self.world > 1 and i < parts - 1 else nullcontext()  # DDP: all-reduce on the last one
            with sync:
                with autocast(self.settings.precision, self.device):
                    terms = self.net(batch, noise.to(self.device), t.to(self.device))
                self.scaler.scale(terms["loss"] / parts).backward()
            for key, value in terms.items():
                sums[key] = sums.get(key, 0.0) + float(value.detach()) / parts
        self.scaler.unscale_(self.optimizer)
        grad = torch.nn.utils.clip_grad_norm_(self.model.parameters(), self.settings.grad_clip)
        self.scaler.step(self.optimizer)
        self.scaler.update()
        return {"lr": lr, "grad_norm": float(grad), **sums}

    def run(self, resume: bool = True) -> Path:
        start = 0
        self.elapsed_before = 0.0  # training seconds of earlier runs of this training: the `time` column continues
        if resume and (self.checkpoint_dir / "state.json").is_file():
            state = load_training(self.checkpoint_dir, self.model, self.optimizer)
            start, self.best = int(state["step"]), state.get("best")
            self.elapsed_before = float(state.get("elapsed", 0.0))
            if state.get("scaler"):
                self.scaler.load_state_dict(state["scaler"])
        surface = self.model.surface_head
        if surface is not None and not surface.fitted:  # once, before the flow's first step (every rank alike)
            stored = load_fit(surface, self.surface_cache) if self.surface_cache is not None else None
            fit = stored if stored is not None else fit_surface_head(surface, self.dataset, self.seed)
            if stored is None and self.surface_cache is not None and self.rank == 0:
                store_fit(surface, self.surface_cache, fit)
            if self.progress and self.rank == 0:
                how = f"loaded from {self.surface_cache}" if stored is not None else "fitted"
                print(f"surface head {how}: {int(fit.get('samples', 0))} samples ({fit.get('positive_share', 0):.1%} fracture), BCE {fit.get('bce', 0):.3f}", flush=True)
        loggers = self.loggers if self.rank == 0 else []
        for logger in loggers:
            logger.open(self.run_dir, start, {"train": asdict(self.settings), **self.meta})
        begun = self.begun = time.time()
        try:
            with _progress(self.progress and self.rank == 0, self.total, start, self.settings.progress_seconds) as bar:
                step = start
                while step < self.total:
                    row = self.train_step(step)
                    step += 1
                    row["time"] = round(self.elapsed(), 3)
                    if step % self.settings.log_every == 0 or step == self.total:
                        for logger in loggers:
                            logger.log(step, row)
                    bar.update(step, row)
                    if self.rank == 0 and self.validator is not None and self.settings.val_every and (step % self.settings.val_every == 0 or step == self.total):
                        self.validate(step, loggers)
                    if self.rank == 0 and (step % self.settings.checkpoint_every == 0 or step == self.total):
                        self.save(step)
                    if self.settings.max_minutes and (time.time() - begun) > 60 * self.settings.max_minutes:
                        if self.rank == 0:
                            self.save(step)
                        break
        finally:
            for logger in loggers:
                logger.close()
        final = self.run_dir / "model.safetensors"
        if self.rank == 0 and step >= self.total:
            save_weights(final, self.model, self.meta)
            atomic_write_text(self.run_dir / "train_done.json", f'{{"steps": {step}}}\n')
        return final

    def validate(self, step: int, loggers: Sequence[Logger]) -> None:
        """Validate; when ``best_metric`` improves, write ``best.safetensors`` and ``best.json``."""
        assert self.validator is not None
        metrics = self.validator(self.model, self.device)
        for logger in loggers:
            logger.log(step, metrics, split="val")
        value = metrics[self.settings.best_metric]
        if improves(value, None if self.best is None else self.best["value"], self.best_mode):
            self.best = {"step": step, "metric": self.settings.best_metric, "mode": self.best_mode, "value": value}
            save_weights(self.run_dir / "best.safetensors", self.model, self.meta)
            atomic_write_text(self.run_dir / "best.json", json.dumps(self.best) + "\n")

    def elapsed(self) -> float:
        """Training seconds so far, over every run of this training (resumes included)."""
        return self.elapsed_before + time.time() - self.begun

    def save(self, step: int) -> None:
        state = {"step": step, "total": self.total, "best": self.best, "scaler": self.scaler.state_dict(), "elapsed": self.elapsed()}
        save_training(self.checkpoint_dir, self.model, self.optimizer, state, self.meta)


def progress_line(step: int, total: int, rate: float, row: dict[str, Any]) -> str:
    """``step 120/2400  2.31 step/s  ETA 0:16:27  loss 0.1234 ...``: position, speed and ETA first,
    so an 80-column view never cuts them; the loss terms follow."""
    eta = str(timedelta(seconds=round((total - step) / rate))) if rate > 0 else "?"
    terms = "  ".join(f"{k} {row[k]:.4g}" for k in LOSS_TERMS if k in row)
    return f"step {step}/{total}  {rate:.3g} step/s  ETA {eta}  {terms}"


class _Lines:
    """Progress for logs (stdout not a terminal): a :func:`progress_line` every ``seconds``."""

    def __init__(self, total: int, start: int, seconds: float):
        self.total, self.start, self.seconds = total, start, seconds
        self.begun = self.last = time.monotonic()

    def update(self, step: int, row: dict[str, Any]) -> None:
        now = time.monotonic()
        if now - self.last >= self.seconds or step == self.total:
            self.last = now
            print(progress_line(step, self.total, (step - self.start) / max(now - self.begun, 1e-9), row), flush=True)


class _Bar:
    """Progress for a terminal: a rich bar with the loss terms."""

    def __init__(self, total: int, start: int):
        from rich.progress import Progress

        from sare.progress import bar_columns

        # the loss terms are cut at 80 columns, not the elapsed time and ETA; rendering holds the
        # GIL: 10 Hz cost a 1-thread CPU run ~25 %
        self.bar = Progress(*bar_columns("train", total), refresh_per_second=1)
        self.task = self.bar.add_task("", total=total, completed=start)

    def update(self, step: int, row: dict[str, Any]) -> None:
        terms = " ".join(f"{k}={row[k]:.4f}" for k in LOSS_TERMS if k in row)
        self.bar.update(self.task, completed=step, description=terms)


class _Silent:
    def update(self, step: int, row: dict[str, Any]) -> None:
        pass


@contextmanager
def _progress(enabled: bool, total: int, start: int, seconds: float) -> Iterator[_Bar | _Lines | _Silent]:
    if not enabled:
        yield _Silent()
    elif not sys.stdout.isatty():
        yield _Lines(total, start, seconds)
    else:
        bar = _Bar(total, start)
        with bar.bar:
            yield bar


def seed_everything(seed: int) -> None:
    torch.manual_seed(seed)
    np.random.seed(seed)
    torch.use_deterministic_algorithms(True, warn_only=True)
