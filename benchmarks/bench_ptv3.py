"""PTv3 on CPU: our torch submanifold conv against spconv's CPU build, and encoder step times.

    python benchmarks/bench_ptv3.py [--reps 2] [--dense-per-query 4] [--fragments 4]

Part 1 times one SubMConv3d forward (no grad) on the voxels of a sphere shell, with the
neighbour map already built (and, separately, the map build). spconv is used when importable
(it is CPU-inference-only: its backward needs CUDA; ``spconv max|err|`` is its largest deviation
from our conv over the timed calls: spconv 2.3.8's multi-threaded CPU path gave wrong outputs on
some calls here, correct ones with ``OMP_NUM_THREADS=1``); run the script with an interpreter that
has it, e.g. a throwaway venv that also sees the project's venv, otherwise spconv prints n/a.
Part 2 times forward + backward of the ``ptv3`` encoder for one object (a sphere of radius 0.5
cut into ``--fragments`` pieces, ``--dense-per-query`` dense samples per query) with the tiny
default and the Pointcept base configuration. Each time is the best of ``--reps`` after a warm-up.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
for path in (ROOT, ROOT / "plugins"):
    if str(path) not in sys.path:
        sys.path.insert(0, str(path))

from sare_ptv3.encoder import POINTCEPT_BASE, PTv3Encoder  # noqa: E402
from sare_ptv3.sparse_conv import SubMConv3d, kernel_map  # noqa: E402

from sare.batch import QueryBatch  # noqa: E402

BASE = {**POINTCEPT_BASE, "drop_path": 0.3, "grid_size": 0.01}


def best_of(fn: Callable[[], object], reps: int) -> float:
    fn()
    times = []
    for _ in range(reps):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def sphere_points(n: int, gen: torch.Generator, radius: float = 0.5) -> tuple[torch.Tensor, torch.Tensor]:
    normal = torch.randn(n, 3, generator=gen)
    normal = normal / normal.norm(dim=1, keepdim=True)
    return normal * radius, normal


def shell_voxels(grid_size: float, gen: torch.Generator) -> torch.Tensor:
    coord, _ = sphere_points(int(40 * math.pi / grid_size**2), gen)
    grid = torch.floor(coord / grid_size).long()
    return torch.unique(grid - grid.min(0).values, dim=0)


def object_batch(num_queries: int, dense_per_query: int, fragments: int, seed: int = 0) -> QueryBatch:
    """One sphere cut into ``fragments`` azimuthal wedges, each in its own (shifted) frame."""
    gen = torch.Generator().manual_seed(seed)

    def split(n):
        coord, normal = sphere_points(n, gen)
        wedge = ((torch.atan2(coord[:, 1], coord[:, 0]) + math.pi) / (2 * math.pi) * fragments).long()
        wedge = wedge.clamp(max=fragments - 1)
        idx = torch.argsort(wedge, stable=True)
        return coord[idx] + wedge[idx, None] * 0.1, normal[idx], torch.bincount(wedge, minlength=fragments)

    q, qn, qcount = split(num_queries)
    d, dn, dcount = split(num_queries * dense_per_query)
    return QueryBatch.single_object(q, qn, qcount, d, dn, dcount)


def bench_layer(grid: torch.Tensor, c_in: int, c_out: int, k: int, reps: int, spconv) -> tuple:
    """(torch map ms, torch conv ms, spconv map+conv ms, spconv conv ms, spconv max |error|)."""
    batch = torch.zeros(len(grid), dtype=torch.long)
    feat = torch.randn(len(grid), c_in, generator=torch.Generator().manual_seed(k))
    ours = SubMConv3d(c_in, c_out, k, bias=True)
    cache: dict = {}
    with torch.no_grad():
        ours_map = best_of(lambda: kernel_map(grid, batch, k), reps)
        reference = ours(feat, grid, batch, cache)
        ours_conv = best_of(lambda: ours(feat, grid, batch, cache), reps)
    row = (f"{ours_map * 1e3:.1f}", f"{ours_conv * 1e3:.1f}")
    if spconv is None:
        return (*row, "n/a", "n/a", "n/a")
    module = spconv.SubMConv3d(c_in, c_out, k, bias=True, indice_key="bench").train()  # eval fails on CPU
    indices = torch.cat([batch[:, None], grid], 1).int()
    shape = (grid.max(0).values + 1).tolist()
    errors = []

    def fresh():
        out = module(spconv.SparseConvTensor(feat, indices, shape, 1))
        errors.append((out.features - reference).abs().max().item())
        return out

    with torch.no_grad():
        module.weight.copy_(ours.weight)
        module.bias.copy_(ours.bias)
        out = fresh()
        sp_map = best_of(fresh, reps)
        sp_conv = best_of(lambda: module(out.replace_feature(feat)), reps)
    return (*row, f"{sp_map * 1e3:.1f}", f"{sp_conv * 1e3:.1f}", f"{max(errors):.1e}")


def bench_sparse_conv(reps: int) -> list[tuple]:
    try:
        import spconv.pytorch as spconv
    except ImportError:
        spconv = None
    grid = shell_voxels(0.01, torch.Generator().manual_seed(0))
    layers = ((6, 32, 5), (32, 32, 3), (64, 64, 3))
    return [
        (f"{c_in}->{c_out} k{k}", len(grid), *bench_layer(grid, c_in, c_out, k, reps, spconv))
        for c_in, c_out, k in layers
    ]


def time_encoder(enc: PTv3Encoder, batch: QueryBatch, reps: int) -> tuple[float, float]:
    """(forward s, forward + backward s) in training mode."""

    def step():
        enc.zero_grad(set_to_none=True)
        enc(batch).square().mean().backward()

    fwd_bwd = best_of(step, reps)
    with torch.no_grad():
        fwd = best_of(lambda: enc(batch), reps)
    return fwd, fwd_bwd


def bench_encoder(
    reps: int, dense_per_query: int, fragments: int
) -> Iterator[tuple[str, int, int, str, str]]:
    for name, config in (("tiny", {}), ("base", BASE)):
        torch.manual_seed(0)
        enc = PTv3Encoder(**config)
        params = sum(p.numel() for p in enc.parameters())
        for m in (1024, 5120):
            fwd, fwd_bwd = time_encoder(enc, object_batch(m, dense_per_query, fragments), reps)
            yield name, params, m, f"{fwd:.2f}", f"{fwd_bwd:.2f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=2)
    parser.add_argument("--dense-per-query", type=int, default=4)
    parser.add_argument("--fragments", type=int, default=4)
    parser.add_argument("--conv-only", action="store_true", help="skip the encoder timings")
    args = parser.parse_args()
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads")
    print("\nSubMConv3d forward, ms (sphere shell r=0.5 at grid 0.01, neighbour map cached)")
    print(
        f"{'layer':<14}{'voxels':>8}{'torch map':>11}{'torch conv':>12}{'spconv map+conv':>17}"
        f"{'spconv conv':>13}{'spconv max|err|':>17}"
    )
    for row in bench_sparse_conv(args.reps):
        print(f"{row[0]:<14}{row[1]:>8}{row[2]:>11}{row[3]:>12}{row[4]:>17}{row[5]:>13}{row[6]:>17}")
    if args.conv_only:
        return
    print(
        f"\nptv3 encoder per object, s ({args.fragments} fragments, "
        f"{args.dense_per_query} dense samples per query, training mode)"
    )
    print(f"{'config':<8}{'params':>12}{'M':>7}{'forward':>10}{'fwd+bwd':>10}")
    for row in bench_encoder(args.reps, args.dense_per_query, args.fragments):
        print(f"{row[0]:<8}{row[1]:>12,}{row[2]:>7}{row[3]:>10}{row[4]:>10}", flush=True)


if __name__ == "__main__":
    main()
