"""Worker processes that share this machine's cores instead of oversubscribing them.

Every spawned process would otherwise start numpy's BLAS, OpenMP and torch with one thread per
core; N such workers on C cores then run N x C threads, and on the 2-core machine two registrar
workers took longer than one process did (197 s against 110 s for the quickstart's first 8
held-out objects with one thread each). :mod:`threadpoolctl` limits the native pools numpy and
scipy have already loaded, at run time, which environment variables set after import cannot.
"""

from __future__ import annotations

import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor


def available_cores() -> int:
    """Cores this process may run on (its CPU affinity where the OS reports it, e.g. under Slurm)."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return max(1, os.cpu_count() or 1)


def threads_per_worker(workers: int, cores: int | None = None) -> int:
    """Each of ``workers`` processes' share of ``cores`` (at least one thread)."""
    return max(1, (cores if cores is not None else available_cores()) // max(1, workers))


def _limit_threads(threads: int) -> None:
    """Pool initializer: cap the BLAS/OpenMP pools and torch's intra-op threads of this worker."""
    import torch
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=threads)
    torch.set_num_threads(threads)


def process_pool(workers: int) -> ProcessPoolExecutor:
    """``workers`` spawned processes (they never inherit torch's thread pools), each limited to its
    share of the cores."""
    return ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"),
                               initializer=_limit_threads, initargs=(threads_per_worker(workers),))
