"""``local`` launcher: jobs inline (``jobs=1``) or in a pool of spawned worker processes."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from concurrent.futures.process import BrokenProcessPool
from typing import TypeVar

from sare.errors import SareError
from sare.interfaces import Launcher
from sare.workers import process_pool

R = TypeVar("R")


class LocalLauncher(Launcher):
    """Run jobs on this machine: inline when ``jobs == 1``, else in ``jobs`` spawned processes.

    Workers come from :func:`sare.workers.process_pool`: spawned (not forked: free of the parent's
    threads and CUDA state), each with its share of the cores, each ending with this process.
    """

    def __init__(self, jobs: int = 1):
        if jobs < 1:
            raise ValueError(f"jobs must be >= 1, got {jobs}")
        self.jobs = jobs

    def launch(self, jobs: Sequence[Callable[[], R]]) -> list[R]:
        if self.jobs == 1 or len(jobs) <= 1:
            return [job() for job in jobs]
        try:
            with process_pool(min(self.jobs, len(jobs))) as pool:
                futures = [pool.submit(job) for job in jobs]
                return [f.result() for f in futures]
        except BrokenProcessPool as exc:
            raise SareError(f"a local worker process died ({exc}); rerun the same command to resume the unfinished points") from None
