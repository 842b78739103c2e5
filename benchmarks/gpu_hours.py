"""GPU-hour estimate of each sweep recipe's paper-size variant, from counted FLOPs.

    python benchmarks/gpu_hours.py [--queries 5120] [--parts 8] [--train-fractures 34000] [--epochs 200]
        [--val-fractures 7700] [--peak-tflops 312] [--utilisation 0.3] [--flops-train G --flops-forward G]

One paper-size (``recipes/sare_gen.yaml``, random weights) training step on one synthetic object
(``--parts`` fragments, ``--queries`` queries) is counted by ``torch.utils.flop_counter`` (the
CPU attention kernel with torch's CUDA formula, as in ``bench_inference.py``): forward, and
forward + backward. A training is ``epochs x train-fractures`` such object-steps; an evaluation
point samples every validation fracture with the recipe's Euler steps: the encoder once, the
rest of the forward once per step plus the final head pass. Each sweep's
trainings are its distinct training keys, its evaluations its points (the paper-size variants
sweep the same axes; `ablation_layer` at paper size sweeps 6 layers instead of 4, noted).
GPU-hours = FLOPs / (peak x utilisation): the defaults are an A100's dense bf16 peak and a
utilisation typical of attention-heavy training with ragged batches; both are assumptions, as is
the training-set size (Breaking Bad everyday with up to 20 pieces, about 80 % of it for training).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parent
sys.path.insert(0, str(ROOT))
from bench_inference import count_flops, random_batch, register_cpu_attention_flops  # noqa: E402

from sare import stages  # noqa: E402
from sare.config import load_recipe  # noqa: E402
from sare.model.build import build_model  # noqa: E402
from sare.plugins import load_plugins  # noqa: E402
from sare.registry import Registry  # noqa: E402
from sare.sweep_points import expand  # noqa: E402

SWEEPS = ("ablation_layer", "ablation_heads", "ablation_allocation", "ablation_encoder", "testtime_scaling", "sare_refine", "rpf_baseline")
#: points of a paper-size sweep where its axis differs from the CPU recipe's
PAPER_POINTS = {"ablation_layer": (6, 6)}  # (trainings, evaluations): head_layer 1-6


def step_flops(queries: int, parts: int) -> tuple[float, float, float]:
    """(encoder, forward, forward + backward) GFLOP of one paper-size training step on one object."""
    recipe = load_recipe(ROOT.parent / "recipes" / "sare_gen.yaml", ["model.encoder.checkpoint=null"])
    registry = load_plugins().registry
    torch.manual_seed(0)
    model = build_model(recipe.model, registry).train()
    batch = random_batch(1, parts, queries, int(recipe.data.dense_per_query), 64)
    noise, t = torch.randn(batch.coord_in.shape), torch.full((1,), 0.5)
    register_cpu_attention_flops()
    with torch.no_grad():
        encoder, _ = count_flops(lambda: model.condition(batch))
        forward, _ = count_flops(lambda: model(batch, noise, t)["loss"])
    total, _ = count_flops(lambda: model(batch, noise, t)["loss"].backward())
    return encoder / 1e9, forward / 1e9, total / 1e9


def sweep_counts(name: str, registry: Registry) -> tuple[int, int]:
    """(distinct trainings, evaluation points) of a sweep recipe."""
    if name in PAPER_POINTS:
        return PAPER_POINTS[name]
    points = expand(load_recipe(ROOT.parent / "recipes" / f"{name}.yaml"))
    return len({stages.train_key(p.recipe, registry) for p in points}), len(points)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--queries", type=int, default=5120)
    ap.add_argument("--parts", type=int, default=8)
    ap.add_argument("--train-fractures", type=int, default=34000)
    ap.add_argument("--val-fractures", type=int, default=7700)
    ap.add_argument("--epochs", type=int, default=200)
    ap.add_argument("--steps", type=int, default=50, help="Euler steps of the paper's sampler")
    ap.add_argument("--peak-tflops", type=float, default=312.0, help="A100 dense bf16")
    ap.add_argument("--utilisation", type=float, default=0.3)
    ap.add_argument("--flops-encoder", type=float, default=None, help="GFLOP; skips the count")
    ap.add_argument("--flops-forward", type=float, default=None, help="GFLOP; skips the count")
    ap.add_argument("--flops-train", type=float, default=None, help="GFLOP; skips the count")
    args = ap.parse_args()
    if None in (args.flops_encoder, args.flops_forward, args.flops_train):
        args.flops_encoder, args.flops_forward, args.flops_train = step_flops(args.queries, args.parts)
    rate = args.peak_tflops * 1e12 * args.utilisation
    train_h = args.epochs * args.train_fractures * args.flops_train * 1e9 / rate / 3600
    per_object = args.flops_encoder + (args.steps + 1) * (args.flops_forward - args.flops_encoder)
    eval_h = args.val_fractures * per_object * 1e9 / rate / 3600
    print(f"one object-step at M = {args.queries}, {args.parts} fragments: forward {args.flops_forward:.0f} GFLOP "
          f"(encoder {args.flops_encoder:.0f}), "
          f"forward + backward {args.flops_train:.0f} GFLOP")
    print(f"one training: {train_h:.1f} GPU-h; one evaluation of {args.val_fractures} fractures: {eval_h:.2f} GPU-h "
          f"({args.peak_tflops:g} TFLOP/s peak x {args.utilisation:g})\n")
    print("| sweep | trainings | evaluations | GPU-hours |\n|---|---:|---:|---:|")
    registry = load_plugins().registry
    for name in SWEEPS:
        trainings, evaluations = sweep_counts(name, registry)
        print(f"| {name} | {trainings} | {evaluations} | {trainings * train_h + evaluations * eval_h:.0f} |")


if __name__ == "__main__":
    main()
