"""The launcher interface: how a sweep runs its independent point jobs.

A job is a picklable zero-argument callable returning a picklable result (a sweep's jobs are
:class:`sare.sweep.PointJob`: recipe YAML text, point label, stage, directories). A launcher
runs them — in this process, in local worker processes, or on a cluster (a submitit/SLURM
plugin would ``executor.submit(job)`` each and gather ``job.result()``) — and returns their
results in the order given. Jobs report their own failures in their result, so a launcher
only raises when it cannot run jobs at all.
"""

from __future__ import annotations

import abc
from collections.abc import Callable, Sequence
from typing import TypeVar

R = TypeVar("R")


class Launcher(abc.ABC):
    """Runs independent jobs; ``jobs`` is the parallelism the user asked for (``run.jobs``, ``--jobs``)."""

    jobs: int

    @abc.abstractmethod
    def launch(self, jobs: Sequence[Callable[[], R]]) -> list[R]:
        """Run every job (in any order, possibly concurrently); return their results in input order."""
