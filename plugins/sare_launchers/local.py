"""``local`` launcher: jobs inline (``jobs=1``) or in a pool of spawned worker processes."""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import TypeVar

from sare.errors import SareError
from sare.interfaces import Launcher

R = TypeVar("R")


def _limit_threads(threads: int) -> None:
    """Worker initializer: share the CPU cores between workers instead of oversubscribing them."""
    os.environ["OMP_NUM_THREADS"] = str(threads)
    import torch

    torch.set_num_threads(threads)


class LocalLauncher(Launcher):
    """Run jobs on this machine: inline when ``jobs == 1``, else in ``jobs`` spawned processes.

    Each worker gets ``cpu_count // jobs`` torch threads (at least one). ``spawn`` (not fork) keeps
    workers free of the parent's threads and CUDA state.
    """

    def __init__(self, jobs: int = 1):
        if jobs < 1:
            raise ValueError(f"jobs must be >= 1, got {jobs}")
        self.jobs = jobs

    def launch(self, jobs: Sequence[Callable[[], R]]) -> list[R]:
        if self.jobs == 1 or len(jobs) <= 1:
            return [job() for job in jobs]
        workers = min(self.jobs, len(jobs))
        threads = max(1, (os.cpu_count() or 1) // workers)
        context = multiprocessing.get_context("spawn")
        try:
            with ProcessPoolExecutor(workers, mp_context=context, initializer=_limit_threads, initargs=(threads,)) as pool:
                futures = [pool.submit(job) for job in jobs]
                return [f.result() for f in futures]
        except BrokenProcessPool as exc:
            raise SareError(f"a local worker process died ({exc}); rerun the same command to resume the unfinished points") from None
