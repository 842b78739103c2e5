"""``csv`` logger: one append-only CSV per split (``metrics.csv``, ``val_metrics.csv``) in the
training directory, and ``learning_curve.png`` drawn from them when the run closes.

Appending costs one line per row; the file is rewritten only on a resume (to drop rows an
interrupted run logged past its checkpoint) and when a row brings a new column.
"""

from __future__ import annotations

import csv
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TextIO

from sare.atomic import atomic_write_text
from sare.interfaces import Logger

FILES = {"train": "metrics.csv", "val": "val_metrics.csv"}
CURVE = "learning_curve.png"


def read_rows(path: Path) -> list[dict[str, str]]:
    if not path.is_file():
        return []
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


def _cell(value: Any) -> str:
    return f"{value:.6g}" if isinstance(value, float) else str(value)


class _Table:
    """One CSV file opened for appending; its header is fixed by the first row."""

    def __init__(self, path: Path, start: int):
        self.path = path
        rows = read_rows(path)
        kept = [r for r in rows if int(r["step"]) <= start]
        self.keys: list[str] = list(rows[0]) if rows else []
        if len(kept) < len(rows):
            self._rewrite(kept)
        self.fh: TextIO | None = None

    def _rewrite(self, rows: list[Mapping[str, Any]]) -> None:
        lines = [",".join(self.keys)] + [",".join(_cell(r.get(k, "")) for k in self.keys) for r in rows]
        atomic_write_text(self.path, "\n".join(lines) + "\n")

    def append(self, row: Mapping[str, Any]) -> None:
        new = [k for k in row if k not in self.keys]
        if new and self.keys:
            self.close()
            self.keys += new
            self._rewrite(read_rows(self.path))
        elif new:
            self.keys = list(row)
            self.path.parent.mkdir(parents=True, exist_ok=True)
            atomic_write_text(self.path, ",".join(self.keys) + "\n")
        if self.fh is None:
            self.fh = self.path.open("a", newline="")
        self.fh.write(",".join(_cell(row.get(k, "")) for k in self.keys) + "\n")
        self.fh.flush()

    def close(self) -> None:
        if self.fh is not None:
            self.fh.close()
            self.fh = None


class CsvLogger(Logger):
    """Rows go to ``<train dir>/metrics.csv`` (training) and ``val_metrics.csv`` (validation),
    columns ``step, <metrics...>``. With ``plot``, ``close`` draws ``learning_curve.png``."""

    def __init__(self, plot: bool = True):
        self.plot = plot
        self.tables: dict[str, _Table] = {}

    def open(self, directory: Path, start: int, config: Mapping[str, Any]) -> None:
        self.directory = Path(directory)
        self.tables = {split: _Table(self.directory / name, start) for split, name in FILES.items()}

    def log(self, step: int, metrics: Mapping[str, float], split: str = "train") -> None:
        self.tables[split].append({"step": step, **metrics})

    def close(self) -> None:
        for table in self.tables.values():
            table.close()
        if self.plot and self.tables and self.tables["train"].path.is_file():
            from sare_loggers.curve import plot_learning_curve

            plot_learning_curve(read_rows(self.tables["train"].path), read_rows(self.tables["val"].path), self.directory / CURVE, self.directory.name)
