"""Worker processes share the cores: each caps its native thread pools at its share."""

from __future__ import annotations

import pytest

from sare.workers import available_cores, process_pool, threads_per_worker


def _pools() -> tuple[int, list[int]]:
    """In a worker: torch's intra-op threads and every loaded BLAS/OpenMP pool's thread count."""
    import numpy as np  # noqa: F401  loads numpy's BLAS
    import torch
    from threadpoolctl import threadpool_info

    return torch.get_num_threads(), [p["num_threads"] for p in threadpool_info()]


@pytest.mark.parametrize(("workers", "cores", "threads"), [(2, 2, 1), (2, 16, 8), (3, 16, 5), (4, 2, 1), (1, 1, 1)])
def test_each_worker_gets_its_share_of_the_cores(workers, cores, threads):
    assert threads_per_worker(workers, cores) == threads


def test_spawned_workers_cap_their_thread_pools():
    workers = 2
    share = threads_per_worker(workers)
    with process_pool(workers) as pool:
        torch_threads, pools = pool.submit(_pools).result()
    assert torch_threads == share
    assert pools and all(n <= share for n in pools)
    assert share == max(1, available_cores() // workers)
