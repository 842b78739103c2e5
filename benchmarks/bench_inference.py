"""Sampling time per object vs the query budget M, with FLOPs and achieved FLOP/s.

    python benchmarks/bench_inference.py [--configs quickstart,sare_gen] [--queries 128,512]
        [--objects 2] [--parts 8] [--sizes even|ragged] [--variants padded:fp32,auto:fp32,auto:bf16]
        [--steps N] [--reps 2] [--clock wall|cpu] [--components-only] [--threads T]
        [--device cpu|cuda] [--json FILE]

For each recipe (``recipes/<config>.yaml``) the model is built from its ``model`` section with
random weights (the ShapeVAE checkpoint is not loaded) and samples poses for a synthetic batch of
``--objects`` objects with ``--parts`` fragments and M queries each (dense samples as the recipe's
``data.dense_per_query`` / ``data.min_dense`` say), with the recipe's sampler (``--steps``
overrides its step count; time scales linearly with it). ``--sizes ragged`` draws unequal
fragment sizes (as real fractures have) instead of equal ones.

Each variant ``attention:precision`` (the DiT's attention backend: ``padded``, ``grouped``,
``jagged`` or ``auto``; ``fp32``, or ``bf16`` / ``fp16`` autocast) runs on the same model, batch
and noise in this one process, so their time ratios are measured under the same load. The first
variant is the reference of each (config, M): every other reports its speed-up and how far one
network evaluation (encoder + backbone at t = 0.5 on the noise, timed as ``encoder_s_per_object``
and ``pass_s_per_object``; also each variant's warm-up) is from the reference's:
``field_rel_diff`` = ||v - v_ref|| / ||v_ref||. Whole sampled assemblies are not compared: with
random weights the sampler is chaotic (1e-6 of extra noise moves its output by ~0.2).
``--components-only`` reports just those two times (best of ``--reps``), without sampling.

Reported per object: time (best and worst of ``--reps`` rounds in which the variants take turns,
so each sees the same load, plus the FLOP-counting run for its variant; ``--clock cpu`` counts
this process's CPU time instead of wall time, for 1-thread runs on a CPU shared with other jobs),
matmul FLOPs counted by ``torch.utils.flop_counter.FlopCounterMode`` on the first padding-free
fp32 run (encoder once, backbone once per step plus the final structure pass; padding is never
counted as work), achieved FLOP/s, and that as a fraction of a plain fp32 ``torch.mm`` timed
after every round (its best). torch's counter knows the CUDA attention kernels but not the CPU
one (``_scaled_dot_product_flash_attention_for_cpu``); the same formula is registered for it
here, and ``of_matmul_no_attention`` keeps the rate without attention FLOPs (how CPU rows were
counted before). ``--threads`` sets ``torch.set_num_threads`` (on a CPU shared with other jobs,
1 thread can be far faster than several: OpenMP threads waiting on each other dominate small ops).
"""

from __future__ import annotations

import argparse
import contextlib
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

from sare_dit.segments import resolve_backend  # noqa: E402

from sare.batch import QueryBatch  # noqa: E402
from sare.config import load_recipe  # noqa: E402
from sare.data.sample import Sample, collate  # noqa: E402
from sare.model.build import build_model  # noqa: E402
from sare.plugins import load_plugins  # noqa: E402

#: recipe overrides for benchmarking with random weights
RANDOM_WEIGHTS = {"sare_gen": ["model.encoder.checkpoint=null"]}
PRECISIONS = {"fp32": None, "bf16": torch.bfloat16, "fp16": torch.float16}
#: aten ops whose FLOPs are attention (the rest are linear layers)
ATTENTION_OPS = ("_scaled_dot_product", "_flash_attention", "_efficient_attention", "_cudnn_attention")


def fragment_counts(rng: np.random.Generator, parts: int, queries: int, ragged: bool) -> np.ndarray:
    """Queries per fragment: an even split, or Dirichlet(1) shares of all but 8 per fragment."""
    if not ragged:
        counts = np.full(parts, queries // parts)
        counts[: queries % parts] += 1
        return counts
    floor = min(8, queries // parts)
    return floor + rng.multinomial(queries - floor * parts, rng.dirichlet(np.ones(parts)))


def random_sample(
    rng: np.random.Generator, parts: int, queries: int, dense_per_query: int, min_dense: int, ragged: bool = False
) -> Sample:
    """A synthetic object: ``parts`` blobs of ``queries`` queries in all, labels at random."""
    counts = fragment_counts(rng, parts, queries, ragged)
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
        partner=np.full(int(counts.sum()), -1), input_rot=np.tile(np.eye(3), (parts, 1, 1)), input_center=np.zeros((parts, 3)),
    )


def random_batch(
    objects: int, parts: int, queries: int, dense_per_query: int, min_dense: int, seed: int = 0, ragged: bool = False
) -> QueryBatch:
    rng = np.random.default_rng(seed)
    return collate([random_sample(rng, parts, queries, dense_per_query, min_dense, ragged) for _ in range(objects)])


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


#: ``wall``: elapsed time; ``cpu``: this process's CPU time (1 thread: the time it actually ran,
#: so the scheduler's waits on a CPU shared with other jobs are left out)
CLOCKS = {"wall": time.perf_counter, "cpu": time.process_time}


def timed(fn: Callable[[], object], device: torch.device, clock: str = "wall") -> float:
    """Time of one call on ``clock``."""
    now = CLOCKS[clock]
    start = now()
    fn()
    sync(device)
    return now() - start


class MatmulRate:
    """The best fp32 FLOP/s of a square ``torch.mm`` (2 n³ FLOPs) seen so far in this run; sampled
    after every round of timed runs, so that it sees the same load they do."""

    def __init__(self, device: torch.device, clock: str):
        n = 4096 if device.type == "cuda" else 1024
        self.device, self.clock, self.flops, self.best = device, clock, 2 * n**3, float("inf")
        self.a, self.b = torch.randn(n, n, device=device), torch.randn(n, n, device=device)
        torch.mm(self.a, self.b)

    def sample(self, reps: int = 3) -> None:
        for _ in range(reps):
            self.best = min(self.best, timed(lambda: torch.mm(self.a, self.b), self.device, self.clock))

    @property
    def rate(self) -> float:
        return self.flops / self.best


def register_cpu_attention_flops() -> None:
    """Count the CPU fused attention kernel with the formula torch uses for the CUDA ones."""
    from torch.utils.flop_counter import flop_registry, register_flop_formula, sdpa_flop_count

    op = torch.ops.aten._scaled_dot_product_flash_attention_for_cpu
    if op in flop_registry:
        return

    @register_flop_formula(op)
    def _sdpa_cpu_flop(query_shape, key_shape, value_shape, *args, out_shape=None, **kwargs) -> int:
        return sdpa_flop_count(query_shape, key_shape, value_shape)


def count_flops(fn: Callable[[], object]) -> tuple[int, int]:
    """(matmul FLOPs, the attention part of them) of one call."""
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        fn()
    per_op = counter.get_flop_counts().get("Global", {})
    attention = sum(n for op, n in per_op.items() if any(name in str(op) for name in ATTENTION_OPS))
    return int(counter.get_total_flops()), int(attention)


def config_model(name: str, device: torch.device, steps: int | None) -> tuple[torch.nn.Module, object, object]:
    recipe = load_recipe(ROOT / "recipes" / f"{name}.yaml", RANDOM_WEIGHTS.get(name, []))
    registry = load_plugins().registry
    torch.manual_seed(0)
    model = build_model(recipe.model, registry).to(device).eval()
    sampler_node = dict(recipe.eval.sampler)
    if steps is not None:
        sampler_node["steps"] = steps
    return model, registry.build("sampler", sampler_node, key="eval.sampler"), recipe


def precision_context(precision: str, device: torch.device) -> contextlib.AbstractContextManager:
    dtype = PRECISIONS[precision]
    return torch.autocast(device.type, dtype=dtype) if dtype is not None else contextlib.nullcontext()


def sampler_run(model, batch, sampler, noise, attention: str, precision: str, device: torch.device) -> Callable[[], object]:
    def run():
        model.backbone.attention = attention  # same weights for every backend
        with precision_context(precision, device):
            return model.predict(batch, sampler, noise)

    return run


@torch.no_grad()
def field(model, batch, noise, attention: str, precision: str, device: torch.device, clock: str) -> tuple[torch.Tensor, float, float]:
    """One network evaluation (encoder + backbone at t = 0.5) in fp32, its encoder and backbone times."""
    model.backbone.attention = attention
    now = CLOCKS[clock]
    with precision_context(precision, device):
        t = torch.full((batch.num_objects,), 0.5, device=device)
        start = now()
        cond = model.condition(batch)
        sync(device)
        encoded = now()
        velocity = model.backbone(noise, t, cond, batch).velocity.float()
        sync(device)
    return velocity, encoded - start, now() - encoded


def parse_variants(text: str, device: torch.device) -> list[tuple[str, str]]:
    """``"padded:fp32,auto:bf16"`` -> [("padded", "fp32"), ("grouped", "bf16")] (``auto`` resolved)."""
    variants = []
    for item in text.split(","):
        attention, _, precision = item.partition(":")
        if precision not in PRECISIONS:
            raise SystemExit(f"--variants: '{item}' needs a precision, one of {', '.join(PRECISIONS)} (attention:precision)")
        try:
            variants.append((resolve_backend(attention, device), precision))
        except ValueError as err:
            raise SystemExit(f"--variants: {err}") from None
    return variants


def bench(args: argparse.Namespace) -> list[dict[str, object]]:
    device = torch.device(args.device)
    if args.clock == "cpu" and (device.type != "cpu" or torch.get_num_threads() != 1):
        raise SystemExit("--clock cpu measures one CPU thread: use it with --device cpu --threads 1")
    variants = parse_variants(args.variants, device)
    if args.reps < 1 and variants[0] != (resolve_backend("auto", device), "fp32"):
        raise SystemExit("--reps 0 times only the FLOP-counting run: use it with the one variant auto:fp32")
    padding_free = [a for a, _ in variants if a != "padded"]
    counted = (padding_free[0] if padding_free else resolve_backend("auto", device), "fp32")
    register_cpu_attention_flops()
    mm = MatmulRate(device, args.clock)
    mm.sample()
    print(f"device {device}, torch threads {torch.get_num_threads()}, fp32 matmul {mm.rate / 1e9:.1f} GFLOP/s")
    rows = []
    for name in args.configs.split(","):
        model, sampler, recipe = config_model(name, device, args.steps)
        params = sum(p.numel() for p in model.parameters())
        trainable = sum(p.numel() for p in model.parameters() if p.requires_grad)
        for m in [int(q) for q in args.queries.split(",")]:
            batch = random_batch(args.objects, args.parts, m, int(recipe.data.dense_per_query), int(recipe.data.min_dense),
                                 ragged=args.sizes == "ragged").to(device)
            noise = torch.randn(batch.coord_in.shape, generator=torch.Generator().manual_seed(1)).to(device)
            dense = int(batch.dense_coord.shape[0]) // args.objects
            if args.components_only:  # encoder and one backbone pass per variant, no sampling
                for v in variants:  # best of max(1, --reps) evaluations
                    encoder_s, pass_s = map(min, zip(*(field(model, batch, noise, *v, device, args.clock)[1:] for _ in range(max(1, args.reps)))))
                    rows.append({"config": name, "M": m, "parts": args.parts, "sizes": args.sizes, "dense": dense, "attention": v[0],
                                 "precision": v[1], "clock": args.clock, "encoder_s_per_object": encoder_s / args.objects,
                                 "pass_s_per_object": pass_s / args.objects})
                    print(json.dumps(rows[-1]))
                continue
            run = {v: sampler_run(model, batch, sampler, noise, *v, device) for v in variants}
            # useful work: the FLOPs of a padding-free fp32 run (timed too when it is a variant: the counter's
            # per-op overhead is small next to these runs, and the best of the rounds is kept)
            start = CLOCKS[args.clock]()
            flops, attention_flops = count_flops(sampler_run(model, batch, sampler, noise, *counted, device))
            times = {v: [] for v in variants}
            if counted in times:
                times[counted].append(CLOCKS[args.clock]() - start)
            # one network evaluation each: the agreement check and the warm-up
            fields = {v: field(model, batch, noise, *v, device, args.clock) for v in variants}
            for _ in range(args.reps):  # the variants take turns, so that they see the same load
                for v in variants:
                    times[v].append(timed(run[v], device, args.clock))
                mm.sample()
            reference = variants[0]
            for v in variants:
                seconds = min(times[v]) / args.objects
                row = {"config": name, "M": m, "steps": sampler.steps, "parts": args.parts, "sizes": args.sizes,
                       "dense": dense, "attention": v[0], "precision": v[1],
                       "clock": args.clock, "s_per_object": seconds, "s_per_object_worst": max(times[v]) / args.objects,
                       "runs": len(times[v]), "encoder_s_per_object": fields[v][1] / args.objects,
                       "pass_s_per_object": fields[v][2] / args.objects,
                       "GFLOP_per_object": flops / args.objects / 1e9,
                       "GFLOP_attention_per_object": attention_flops / args.objects / 1e9,
                       "GFLOP_s": flops / args.objects / seconds / 1e9, "params": params, "trainable": trainable}
                if v != reference:
                    row |= {"speedup": min(times[reference]) / min(times[v]),
                            "field_rel_diff": float((fields[v][0] - fields[reference][0]).norm() / fields[reference][0].norm())}
                rows.append(row)
                print(json.dumps(row))
    for row in rows:  # rates against the best matmul rate of the whole run
        row["matmul_GFLOP_s"] = mm.rate / 1e9
        if "GFLOP_s" not in row:  # --components-only
            continue
        row["of_matmul"] = row["GFLOP_s"] * 1e9 / mm.rate
        row["of_matmul_no_attention"] = (row["GFLOP_per_object"] - row["GFLOP_attention_per_object"]) / row["s_per_object"] * 1e9 / mm.rate
    print(f"fp32 matmul, best over the run: {mm.rate / 1e9:.1f} GFLOP/s")
    return rows


def growth(rows: list[dict[str, object]], column: str) -> list[str]:
    """Ratios of ``column`` between consecutive budgets M of one (config, attention, precision)."""
    lines, last = [], {}
    for r in rows:
        key = (r["config"], r["attention"], r["precision"])
        if key in last:
            m0, s0 = last[key]
            lines.append(f"{key[0]} {key[1]} {key[2]}: M {m0} -> {r['M']}: {column} x{r[column] / s0:.2f}")
        last[key] = (r["M"], r[column])
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--configs", default="quickstart,sare_gen")
    parser.add_argument("--queries", default="128,512")
    parser.add_argument("--objects", type=int, default=2)
    parser.add_argument("--parts", type=int, default=8)
    parser.add_argument("--sizes", choices=("even", "ragged"), default="even", help="fragment sizes")
    parser.add_argument("--variants", default="auto:fp32", help="attention:precision pairs to compare, comma-separated")
    parser.add_argument("--steps", type=int, default=None, help="sampler steps (default: the recipe's)")
    parser.add_argument("--reps", type=int, default=2, help="timed rounds (0: only the FLOP-counting run, of auto:fp32)")
    parser.add_argument("--components-only", action="store_true",
                        help="time the encoder and one backbone pass per variant instead of sampling")
    parser.add_argument("--clock", choices=tuple(CLOCKS), default="wall", help="wall time, or CPU time (1 thread)")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--json", default=None, help="also write the rows to this file")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    rows = bench(args)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    if args.components_only:
        for line in growth(rows, "encoder_s_per_object") + growth(rows, "pass_s_per_object"):
            print(line)
        return
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"sampling time per object ({args.objects} objects x {args.parts} {args.sizes} fragments, device {args.device}, "
                        f"{args.clock} clock)")
    for col in ("config", "M", "steps", "dense/obj", "attention", "precision", "s/object (worst)", "speed-up", "GFLOP/object (attention)",
                "GFLOP/s", "% of fp32 mm (w/o attention)", "field vs ref"):
        table.add_column(col, justify="right")
    for r in rows:
        diff = f"{r['field_rel_diff']:.1e}" if "speedup" in r else "ref"
        table.add_row(str(r["config"]), str(r["M"]), str(r["steps"]), str(r["dense"]), str(r["attention"]), str(r["precision"]),
                      f"{r['s_per_object']:.3f} ({r['s_per_object_worst']:.3f})", f"{r.get('speedup', 1.0):.2f}",
                      f"{r['GFLOP_per_object']:.1f} ({r['GFLOP_attention_per_object']:.1f})", f"{r['GFLOP_s']:.1f}",
                      f"{100 * r['of_matmul']:.0f} ({100 * r['of_matmul_no_attention']:.0f})", diff)
    Console(width=160).print(table)
    for line in growth(rows, "s_per_object"):
        print(line)


if __name__ == "__main__":
    main()
