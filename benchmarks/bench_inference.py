"""Sampling time per object vs the query budget M, with FLOPs and achieved FLOP/s.

    python benchmarks/bench_inference.py [--configs quickstart,sare_gen] [--queries 128,512]
        [--objects 2] [--parts 8] [--steps N] [--reps 2] [--threads T] [--device cpu|cuda] [--json FILE]

For each recipe (``recipes/<config>.yaml``) the model is built from its ``model`` section with
random weights (the ShapeVAE checkpoint is not loaded) and samples poses for a synthetic batch of
``--objects`` objects with ``--parts`` fragments and M queries each (dense samples as the recipe's
``data.dense_per_query`` / ``data.min_dense`` say), with the recipe's sampler (``--steps``
overrides its step count; time scales linearly with it). Reported per object: wall time (best of
``--reps`` after a warm-up), matmul FLOPs counted by ``torch.utils.flop_counter.FlopCounterMode``
(encoder once, backbone once per step plus the final structure pass), achieved FLOP/s, and that as
a fraction of a plain fp32 ``torch.mm`` measured in the same run on the same device.
``--threads`` sets ``torch.set_num_threads`` (on a CPU shared with other jobs, 1 thread can be far
faster than several: OpenMP threads waiting on each other dominate small ops).
"""

from __future__ import annotations

import argparse
import functools
import json
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
for path in (ROOT, ROOT / "plugins"):
    if str(path) not in sys.path:
        sys.path.insert(0, str(path))

from sare.batch import QueryBatch  # noqa: E402
from sare.config import load_recipe  # noqa: E402
from sare.data.preprocess import Sample, collate  # noqa: E402
from sare.model.build import build_model  # noqa: E402
from sare.plugins import default_plugins  # noqa: E402

#: recipe overrides for benchmarking with random weights
RANDOM_WEIGHTS = {"sare_gen": ["model.encoder.checkpoint=null"]}


def random_sample(rng: np.random.Generator, parts: int, queries: int, dense_per_query: int, min_dense: int) -> Sample:
    """A synthetic object: ``parts`` blobs, ``queries`` queries split evenly, labels at random."""
    counts = np.full(parts, queries // parts)
    counts[: queries % parts] += 1
    dense_counts = np.maximum(min_dense, dense_per_query * counts)

    def unit(n: int) -> np.ndarray:
        v = rng.normal(size=(n, 3))
        return (v / np.linalg.norm(v, axis=1, keepdims=True)).astype(np.float32)

    centers = rng.normal(scale=0.5, size=(parts, 3))
    coord_in = np.concatenate([0.2 * unit(int(m)) for m in counts])
    coord_gt = coord_in + np.repeat(centers, counts, axis=0).astype(np.float32)
    contact = (rng.random((parts, parts)) < 0.3).astype(np.float32)
    contact = np.triu(contact, 1) + np.triu(contact, 1).T
    known = np.zeros(parts, dtype=bool)
    known[0] = True
    return Sample(
        name="synthetic", names=[f"piece_{i}" for i in range(parts)], coord_in=coord_in, normal_in=unit(int(counts.sum())),
        coord_gt=coord_gt, counts=counts, dense_coord=np.concatenate([0.2 * unit(int(d)) for d in dense_counts]),
        dense_normal=unit(int(dense_counts.sum())), dense_counts=dense_counts, anchor=0, hard=known.copy(), known=known,
        frac_label=(rng.random(int(counts.sum())) < 0.3).astype(np.float32), contact=contact, scale=1.0,
        input_rot=np.tile(np.eye(3), (parts, 1, 1)), input_center=np.zeros((parts, 3)),
    )


def random_batch(objects: int, parts: int, queries: int, dense_per_query: int, min_dense: int, seed: int = 0) -> QueryBatch:
    rng = np.random.default_rng(seed)
    return collate([random_sample(rng, parts, queries, dense_per_query, min_dense) for _ in range(objects)])


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def best_of(fn: Callable[[], object], reps: int, device: torch.device) -> float:
    fn()
    sync(device)
    times = []
    for _ in range(reps):
        start = time.perf_counter()
        fn()
        sync(device)
        times.append(time.perf_counter() - start)
    return min(times)


def count_flops(fn: Callable[[], object]) -> int:
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        fn()
    return int(counter.get_total_flops())


def matmul_peak(device: torch.device, reps: int) -> float:
    """fp32 FLOP/s of one square ``torch.mm`` (2 n³ FLOPs)."""
    n = 4096 if device.type == "cuda" else 1024
    a, b = torch.randn(n, n, device=device), torch.randn(n, n, device=device)
    return 2 * n**3 / best_of(lambda: torch.mm(a, b), max(3, reps), device)


def config_model(name: str, device: torch.device, steps: int | None) -> tuple[torch.nn.Module, object, object]:
    recipe = load_recipe(ROOT / "recipes" / f"{name}.yaml", RANDOM_WEIGHTS.get(name, []))
    registry = default_plugins().registry
    torch.manual_seed(0)
    model = build_model(recipe.model, registry).to(device).eval()
    sampler_node = dict(recipe.eval.sampler)
    if steps is not None:
        sampler_node["steps"] = steps
    return model, registry.build("sampler", sampler_node, key="eval.sampler"), recipe


def bench(args: argparse.Namespace) -> list[dict[str, object]]:
    device = torch.device(args.device)
    peak = matmul_peak(device, args.reps)
    print(f"device {device}, torch threads {torch.get_num_threads()}, fp32 matmul {peak / 1e9:.1f} GFLOP/s")
    rows = []
    for name in args.configs.split(","):
        model, sampler, recipe = config_model(name, device, args.steps)
        params = sum(p.numel() for p in model.parameters())
        trainable = sum(p.numel() for p in model.parameters() if p.requires_grad)
        for m in [int(q) for q in args.queries.split(",")]:
            batch = random_batch(args.objects, args.parts, m, int(recipe.data.dense_per_query), int(recipe.data.min_dense)).to(device)
            noise = torch.randn(batch.coord_in.shape, generator=torch.Generator().manual_seed(1)).to(device)

            predict = functools.partial(model.predict, batch, sampler, noise)
            seconds = best_of(predict, args.reps, device) / args.objects
            flops = count_flops(predict) / args.objects
            rows.append({"config": name, "M": m, "steps": sampler.steps, "dense": int(batch.dense_coord.shape[0]) // args.objects,
                         "s_per_object": seconds, "GFLOP_per_object": flops / 1e9, "GFLOP_s": flops / seconds / 1e9,
                         "of_matmul": flops / seconds / peak, "params": params, "trainable": trainable})
            print(json.dumps(rows[-1]))
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--configs", default="quickstart,sare_gen")
    parser.add_argument("--queries", default="128,512")
    parser.add_argument("--objects", type=int, default=2)
    parser.add_argument("--parts", type=int, default=8)
    parser.add_argument("--steps", type=int, default=None, help="sampler steps (default: the recipe's)")
    parser.add_argument("--reps", type=int, default=2)
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--json", default=None, help="also write the rows to this file")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    rows = bench(args)
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"sampling time per object ({args.objects} objects x {args.parts} fragments, device {args.device})")
    for col in ("config", "M", "steps", "dense/obj", "s/object", "GFLOP/object", "GFLOP/s", "% of fp32 mm", "params (trainable)"):
        table.add_column(col, justify="right")
    for r in rows:
        table.add_row(str(r["config"]), str(r["M"]), str(r["steps"]), str(r["dense"]), f"{r['s_per_object']:.3f}",
                      f"{r['GFLOP_per_object']:.2f}", f"{r['GFLOP_s']:.1f}", f"{100 * r['of_matmul']:.0f}",
                      f"{r['params'] / 1e6:.2f}M ({r['trainable'] / 1e6:.2f}M)")
    Console(width=140).print(table)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
