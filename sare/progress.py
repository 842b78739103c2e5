"""Progress of long commands (evaluation, data generation, ``sare assemble``), in a terminal and in a log.

In a terminal: a rich bar whose elapsed and remaining times keep their width (at 80 columns a
long description is cut instead of the times). Without one (a log file, a CI job, a Slurm job's
stdout): one line every ``seconds``, as training prints, so a long command is never silent.
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from datetime import timedelta
from typing import Any, TypeVar

T = TypeVar("T")

#: seconds between progress lines when stdout is not a terminal (``train.progress_seconds`` for runs)
PROGRESS_SECONDS = 30.0


def clock(seconds: float) -> str:
    """``0:01:05`` for 65.2 s."""
    return str(timedelta(seconds=round(seconds)))


def bar_columns(label: str, total: int) -> list[Any]:
    """Columns of a rich bar: label, bar, count, elapsed, remaining, then the description, which
    alone is cut (with an ellipsis) when the terminal is narrow: the others keep their width."""
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )
    from rich.table import Column

    digits = len(str(total))
    return [TextColumn(label, table_column=Column(no_wrap=True, min_width=len(label))),
            BarColumn(bar_width=20, table_column=Column(min_width=10)),
            MofNCompleteColumn(table_column=Column(no_wrap=True, min_width=2 * digits + 1)),
            TimeElapsedColumn(table_column=Column(no_wrap=True, min_width=7)), TimeRemainingColumn(table_column=Column(no_wrap=True, min_width=7)),
            TextColumn("{task.description}", table_column=Column(no_wrap=True, overflow="ellipsis"))]


class Lines:
    """Progress as log lines: ``label 12/40  0.31/s  elapsed 0:00:39  ETA 0:01:30  note`` every ``seconds``."""

    def __init__(self, label: str, total: int, seconds: float, start: int = 0):
        self.label, self.total, self.seconds, self.done, self.start = label, total, seconds, start, start
        self.begun = self.last = time.monotonic()

    def advance(self, n: int = 1, note: str = "") -> None:
        self.done += n
        now = time.monotonic()
        if now - self.last >= self.seconds or self.done >= self.total:
            self.last = now
            print(self.line(now, note), flush=True)

    def line(self, now: float, note: str = "") -> str:
        spent = now - self.begun
        rate = (self.done - self.start) / spent if spent > 0 else 0.0
        eta = clock((self.total - self.done) / rate) if rate > 0 else "?"
        return f"{self.label} {self.done}/{self.total}  {rate:.3g}/s  elapsed {clock(spent)}  ETA {eta}" + (f"  {note}" if note else "")


class _Bar:
    def __init__(self, label: str, total: int):
        from rich.progress import Progress

        self.bar = Progress(*bar_columns(label, total), refresh_per_second=1)
        self.task = self.bar.add_task("", total=total)

    def advance(self, n: int = 1, note: str = "") -> None:
        self.bar.update(self.task, advance=n, description=note)


class _Silent:
    def advance(self, n: int = 1, note: str = "") -> None:
        pass


@contextmanager
def progress(label: str, total: int, enabled: bool = True, seconds: float = PROGRESS_SECONDS) -> Iterator[Lines | _Bar | _Silent]:
    """A progress reporter with ``advance(n, note)``: a bar in a terminal, :class:`Lines` otherwise."""
    if not enabled:
        yield _Silent()
    elif not sys.stdout.isatty():
        yield Lines(label, total, seconds)
    else:
        bar = _Bar(label, total)
        with bar.bar:
            yield bar


def track(items: Iterable[T], label: str, enabled: bool = True, seconds: float = PROGRESS_SECONDS) -> Iterator[T]:
    """``items`` one by one, reporting progress after each."""
    items = list(items)
    with progress(label, len(items), enabled, seconds) as bar:
        for item in items:
            yield item
            bar.advance()


@contextmanager
def heartbeat(label: str, enabled: bool = True, seconds: float = PROGRESS_SECONDS) -> Iterator[Stage]:
    """For work with no count to show (one assembly): ``label: <stage> (elapsed 0:02:10)`` every
    ``seconds`` from a background thread, with the stage the caller last set (``stage.now = ...``)."""
    stage = Stage()
    if not enabled:
        yield stage
        return
    stop = threading.Event()
    begun = time.monotonic()

    def beat() -> None:
        while not stop.wait(max(seconds, 0.05)):
            print(f"{label}: {stage.now} (elapsed {clock(time.monotonic() - begun)})", flush=True)

    thread = threading.Thread(target=beat, name="sare-heartbeat", daemon=True)
    thread.start()
    try:
        yield stage
    finally:
        stop.set()
        thread.join()


class Stage:
    """What a :func:`heartbeat` reports as going on now."""

    def __init__(self) -> None:
        self.now = "starting"
