"""Training settings: the ``train`` section of a recipe (torch-free, so recipes load cheaply)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from sare.value_ranges import bounded, check_bounds


@dataclass
class TrainSettings:
    epochs: int = bounded(200, ge=1)
    max_steps: int | None = bounded(None, ge=1)  # overrides epochs when set
    max_minutes: float | None = bounded(None, gt=0)  # stop early (checkpointed, resumable) after this long
    batch_size: int = bounded(32, ge=1)  # global batch of one optimizer step, split across DDP processes
    accumulate: int = bounded(1, ge=1)  # forward/backward passes per optimizer step: each process's share of the batch in this many micro-batches
    precision: str = "fp32"  # fp32 | bf16 | fp16 (autocast; fp16 with loss scaling)
    lr: float = bounded(1e-4, gt=0)
    min_lr: float = bounded(1e-5, ge=0)
    constant_fraction: float = bounded(0.5, ge=0, le=1)  # constant lr for this fraction of the steps, then cosine
    weight_decay: float = 1e-6
    grad_clip: float = bounded(1.0, gt=0)
    timestep: str = "uniform"  # uniform | u_shaped (RPF)
    log_every: int = bounded(10, ge=1)
    checkpoint_every: int = bounded(200, ge=1)
    val_every: int | None = bounded(None, ge=1)  # evaluate the first val_objects of val_split every this many steps; None: never
    val_objects: int = bounded(16, ge=1)
    val_split: str = "val"
    best_metric: str = "PA"  # validation metric that picks best.safetensors
    best_mode: str | None = None  # max | min; None: max for PA, min for every other metric (CD, RMSE, losses)
    loggers: list[Any] = field(default_factory=lambda: ["csv"])  # logger components, all receive every row
    progress_seconds: float = bounded(30.0, ge=0)  # when stdout is not a terminal: a progress line this often

    def __post_init__(self) -> None:  # the recipe schema's ranges also hold for settings built in Python
        check_bounds(vars(self), TrainSettings, "TrainSettings", "train.")


#: ``train`` keys that do not change the trained weights (left out of the checkpoint's key)
NON_WEIGHT_KEYS = ("val_every", "val_objects", "val_split", "best_metric", "best_mode", "loggers", "progress_seconds")
#: keys added after checkpoints were first keyed: hashed only when set away from their default,
#: so existing trainings keep their key
LATER_KEYS = {"accumulate": 1, "precision": "fp32"}


def weight_settings(train: dict[str, Any]) -> dict[str, Any]:
    """The part of a ``train`` section that determines the trained weights (for checkpoint keys)."""
    return {k: v for k, v in train.items() if k not in NON_WEIGHT_KEYS and not (k in LATER_KEYS and v == LATER_KEYS[k])}
