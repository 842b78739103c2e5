"""``wandb`` logger: a Weights & Biases run per training directory, keys ``<split>/<metric>``.

``mode: offline`` writes the run under ``<train dir>/wandb`` without a network (upload later
with ``wandb sync``). The run id is kept in ``<train dir>/wandb_run_id``, so a resumed training
continues the same run; W&B keeps the rows it already has and ignores replayed steps.
"""

from __future__ import annotations

import uuid
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from sare.errors import ConfigError, SareError
from sare.interfaces import Logger

MODES = ("online", "offline", "disabled")


class WandbLogger(Logger):
    REQUIRES = "wandb"
    TEST_CONFIG = {"mode": "offline"}

    def __init__(self, project: str = "sare", entity: str | None = None, name: str | None = None, mode: str = "online", tags: tuple[str, ...] = ()):
        if mode not in MODES:
            raise ConfigError(f"wandb logger: mode '{mode}' is not one of {', '.join(MODES)}")
        self.project, self.entity, self.name, self.mode, self.tags = project, entity, name, mode, list(tags)

    def open(self, directory: Path, start: int, config: Mapping[str, Any]) -> None:
        try:
            import wandb
        except ImportError:
            raise SareError("train.loggers: 'wandb' needs the wandb package: pip install 'sare[wandb]'") from None
        directory = Path(directory)
        id_file = directory / "wandb_run_id"
        if not id_file.is_file():
            directory.mkdir(parents=True, exist_ok=True)
            id_file.write_text(uuid.uuid4().hex[:12] + "\n")
        self.run = wandb.init(project=self.project, entity=self.entity, name=self.name or directory.name, mode=self.mode, tags=self.tags,
                              dir=str(directory), id=id_file.read_text().strip(), resume="allow", config=dict(config),
                              settings=wandb.Settings(console="off", silent=True))

    def log(self, step: int, metrics: Mapping[str, float], split: str = "train") -> None:
        self.run.log({f"{split}/{k}": v for k, v in metrics.items()}, step=step)

    def close(self) -> None:
        import wandb

        self.run.finish()
        wandb.teardown()  # finish() returns before the service has written the run file; this waits for it
