"""Training settings: the ``train`` section of a recipe (torch-free, so recipes load cheaply)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class TrainSettings:
    epochs: int = 200
    max_steps: int | None = None  # overrides epochs when set
    max_minutes: float | None = None  # stop early (checkpointed, resumable) after this long
    batch_size: int = 32  # global batch, split across DDP processes
    lr: float = 1e-4
    min_lr: float = 1e-5
    constant_fraction: float = 0.5  # constant lr for this fraction of the steps, then cosine
    weight_decay: float = 1e-6
    grad_clip: float = 1.0
    timestep: str = "uniform"  # uniform | u_shaped (RPF)
    log_every: int = 10
    checkpoint_every: int = 200
