"""``tensorboard`` logger: event files under ``<train dir>/<subdir>``, tags ``<split>/<metric>``."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from sare.errors import SareError
from sare.interfaces import Logger


class TensorBoardLogger(Logger):
    """``tensorboard --logdir <train dir>/tensorboard``. On a resume the events past the restart
    step are purged (``SummaryWriter(purge_step=...)``), so curves do not double back."""

    REQUIRES = "tensorboard"

    def __init__(self, subdir: str = "tensorboard", flush_secs: int = 30):
        self.subdir, self.flush_secs = subdir, flush_secs

    def open(self, directory: Path, start: int, config: Mapping[str, Any]) -> None:
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:
            raise SareError("train.loggers: 'tensorboard' needs the tensorboard package: pip install 'sare[tensorboard]'") from None
        self.writer = SummaryWriter(str(Path(directory) / self.subdir), purge_step=start + 1 if start else None, flush_secs=self.flush_secs)

    def log(self, step: int, metrics: Mapping[str, float], split: str = "train") -> None:
        for key, value in metrics.items():
            self.writer.add_scalar(f"{split}/{key}", value, step)

    def close(self) -> None:
        self.writer.close()
