"""How many intra-op threads a stage's torch uses (``run.threads``).

A number is used as given. Unset (``null``), the count follows the machine: the cores this process
may run on minus the 1-minute load average, rounded, at least 1. An idle 2-core machine gets 2
(the quickstart trains 5.7 step/s with 2 threads against 4.2 with 1), a loaded one 1 (two threads
fighting other processes for 2 cores trained at 0.07-0.14 step/s against 2.0 with one). Where the
load is unknown (no ``os.getloadavg``), 1 on at most 2 cores, else every core.
"""

from __future__ import annotations

import os


def cores() -> int:
    """The cores this process may run on (its CPU affinity, else the machine's count)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def choose(requested: int | None, available: int | None = None, load: float | None = None) -> tuple[int, str]:
    """(threads, why) for ``run.threads`` = ``requested``; ``available`` and ``load`` default to
    this machine's cores and 1-minute load average."""
    if requested:
        return int(requested), "run.threads"
    available = cores() if available is None else available
    if load is None:
        try:
            load = os.getloadavg()[0]
        except (AttributeError, OSError):
            return (1 if available <= 2 else available), f"run.threads unset: {available} cores, load unknown"
    return max(1, min(available, round(available - load))), f"run.threads unset: {available} cores, 1-min load {load:.1f}"
