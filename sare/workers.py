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
import threading
import time
from concurrent.futures import ProcessPoolExecutor

#: how often a worker checks that the process that started it is still alive
PARENT_POLL_SECONDS = 0.5


def available_cores() -> int:
    """Cores this process may run on (its CPU affinity where the OS reports it, e.g. under Slurm)."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return max(1, os.cpu_count() or 1)


def threads_per_worker(workers: int, cores: int | None = None) -> int:
    """Each of ``workers`` processes' share of ``cores`` (at least one thread)."""
    return max(1, (cores if cores is not None else available_cores()) // max(1, workers))


def exit_with_parent(parent: int, poll: float = PARENT_POLL_SECONDS) -> threading.Thread:
    """A daemon thread that ends this process once ``parent`` is gone (its parent pid changes:
    the orphan was adopted). A parent killed with SIGKILL runs no clean-up, so without this its
    workers (and through them multiprocessing's resource tracker, which waits for every holder
    of its pipe) would run on. A thread rather than Linux's ``PR_SET_PDEATHSIG``: that signal
    follows the parent *thread* that started the worker, and it is Linux-only."""

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(poll)
        os._exit(1)

    thread = threading.Thread(target=watch, name="sare-parent-watch", daemon=True)
    thread.start()
    return thread


def _init_worker(threads: int, parent: int) -> None:
    """Pool initializer: exit with the parent; cap the BLAS/OpenMP pools and torch's intra-op
    threads of this worker."""
    exit_with_parent(parent)
    import torch
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=threads)
    torch.set_num_threads(threads)


def process_pool(workers: int) -> ProcessPoolExecutor:
    """``workers`` spawned processes (they never inherit torch's thread pools), each limited to its
    share of the cores, each ending when this process ends, however it ends."""
    return ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"),
                               initializer=_init_worker, initargs=(threads_per_worker(workers), os.getpid()))
