"""Waiting on submitted jobs with a line every ``seconds``: the jobs' own output goes to their
logs, so without these lines a sweep's stdout (a log file, a Slurm job, no terminal) would be
silent for hours, where training and evaluation print progress at the same pace."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from sare.progress import PROGRESS_SECONDS, clock

#: job states (Slurm's, submitit's local executor's) that mean the job is running, not queued
RUNNING_STATES = frozenset({"RUNNING", "COMPLETING"})


@dataclass(frozen=True)
class Counts:
    done: int
    failed: int
    running: int
    waiting: int

    def line(self, label: str, elapsed: float) -> str:
        total = self.done + self.failed + self.running + self.waiting
        return (f"{label}: {self.done}/{total} done, {self.failed} failed, {self.running} running, {self.waiting} waiting  "
                f"elapsed {clock(elapsed)}")


def count(jobs: Sequence[Any], outcome: dict[int, bool]) -> Counts:
    """Tally submitit jobs by state; ``outcome`` caches whether each finished job failed (read
    once: finding out unpickles its result)."""
    running = waiting = 0
    for i, job in enumerate(jobs):
        if i in outcome:
            continue
        if job.done():
            outcome[i] = job.exception() is not None
        elif str(job.state).upper() in RUNNING_STATES:
            running += 1
        else:
            waiting += 1
    failed = sum(outcome.values())
    return Counts(len(outcome) - failed, failed, running, waiting)


def wait_for(jobs: Sequence[Any], label: str = "submitit jobs", seconds: float = PROGRESS_SECONDS,
             sleep: Callable[[float], None] = time.sleep) -> Counts:
    """Return once every job has finished (or failed), printing their counts every ``seconds``
    and once at the end."""
    outcome: dict[int, bool] = {}
    begun = last = time.monotonic()
    while True:
        counts = count(jobs, outcome)
        now = time.monotonic()
        finished = len(outcome) == len(jobs)
        if finished or now - last >= seconds:
            print(counts.line(label, now - begun), flush=True)
            last = now
        if finished:
            return counts
        sleep(min(max(seconds, 0.2), 1.0))  # a finished job is noticed within a second; states are cached by submitit
