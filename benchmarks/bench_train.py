"""Training step time and samples/s, against the data pipeline's objects/s.

    python benchmarks/bench_train.py [--recipe recipes/quickstart.yaml] [--steps 10] [--objects 16]
        [--synthetic] [--parts 8] [--threads T] [--device cpu|cuda] [--precision fp32[,bf16,...]] [--rounds R] [--json FILE] [key=value ...]

Model: built from the recipe's ``model`` section (random weights), AdamW, one step = forward,
backward, gradient clipping and the optimiser update on a batch of ``train.batch_size`` objects
collated beforehand (best and median of ``--steps`` after a warm-up step), the forward pass under
``--precision`` autocast as ``train.precision`` runs it. Several precisions (``fp32,bf16``) are
timed in one process, alternating ``--rounds`` times (each its own model from the same initial
weights, a fresh optimiser per round), with the median step time of each relative to the first.
Data (skipped with ``--synthetic``): over the first ``--objects`` training objects of
``data.root``, (a) first-epoch preprocessing (read + surface sampling + query allocation and FPS,
cached afterwards) and (b) the per-epoch work (random poses + collation), each as objects/s; the
training step consumes ``batch_size / step time`` objects/s. ``--synthetic`` times the model on
random objects (``--parts`` fragments, ``data.queries`` queries), e.g. at paper size without data.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parent
sys.path.insert(0, str(ROOT))
from bench_inference import random_batch, sync  # noqa: E402

from sare.config import load_recipe  # noqa: E402
from sare.data.sample import collate  # noqa: E402
from sare.model.build import build_model  # noqa: E402
from sare.plugins import load_plugins  # noqa: E402
from sare.precision import autocast, check_precision, grad_scaler  # noqa: E402
from sare.stages import make_dataset  # noqa: E402


def data_throughput(recipe, registry, objects: int, batch_size: int) -> tuple[dict[str, float], list]:
    dataset = make_dataset(recipe, registry, "train", train=True)
    n = min(objects, len(dataset))
    start = time.perf_counter()
    for i in range(n):
        dataset.geometry(i)
    first = n / (time.perf_counter() - start)
    start = time.perf_counter()
    samples = [dataset.get(i, epoch=1) for i in range(n)]
    for j in range(0, n, batch_size):
        collate(samples[j : j + batch_size])
    posing = n / (time.perf_counter() - start)
    return {"objects": n, "preprocess_obj_s": first, "pose_collate_obj_s": posing}, samples


def train_steps(model: torch.nn.Module, batch, steps: int, device: torch.device, precision: str = "fp32") -> list[float]:
    optimizer = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=1e-4)
    batch = batch.to(device)
    g = torch.Generator().manual_seed(0)
    noise = torch.randn(batch.coord_in.shape, generator=g).to(device)
    t = torch.rand(batch.num_objects, generator=g).to(device)
    model.train()
    scaler = grad_scaler(precision, device)
    times = []
    for _ in range(steps + 1):
        sync(device)
        begun = time.perf_counter()
        with autocast(precision, device):
            loss = model(batch, noise, t)["loss"]
        optimizer.zero_grad(set_to_none=True)
        scaler.scale(loss).backward()
        scaler.unscale_(optimizer)
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        scaler.step(optimizer)
        scaler.update()
        sync(device)
        times.append(time.perf_counter() - begun)
    return times[1:]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--recipe", default=str(ROOT.parent / "recipes" / "quickstart.yaml"))
    parser.add_argument("--steps", type=int, default=10)
    parser.add_argument("--objects", type=int, default=16)
    parser.add_argument("--synthetic", action="store_true", help="random objects; no dataset needed")
    parser.add_argument("--parts", type=int, default=8)
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--precision", default="fp32", help="comma list of fp32 | bf16 | fp16, timed alternately")
    parser.add_argument("--rounds", type=int, default=1, help="alternations of the precisions (each --steps steps)")
    parser.add_argument("--json", default=None)
    parser.add_argument("overrides", nargs="*", help="recipe overrides, e.g. train.batch_size=4")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    recipe = load_recipe(args.recipe, args.overrides)
    registry = load_plugins().registry
    bs = int(recipe.train.batch_size)
    row: dict[str, object] = {"recipe": Path(args.recipe).stem, "device": str(device), "threads": torch.get_num_threads(), "batch_size": bs, "precision": args.precision, "rounds": args.rounds}
    if args.synthetic:
        d = recipe.data
        batch = random_batch(bs, args.parts, int(d.queries), int(d.dense_per_query), int(d.min_dense))
    else:
        stats, samples = data_throughput(recipe, registry, max(args.objects, bs), bs)
        row.update(stats)
        batch = collate(samples[:bs])
    precisions = [check_precision(p, "--precision") for p in args.precision.split(",")]
    models = {}
    for p in precisions:
        torch.manual_seed(0)
        models[p] = build_model(recipe.model, registry, timestep=str(recipe.train.timestep)).to(device)
    times: dict[str, list[float]] = {p: [] for p in precisions}
    for _ in range(args.rounds):
        for p in precisions:
            times[p] += train_steps(models[p], batch, args.steps, device, p)
    model = models[precisions[0]]
    step = statistics.median(times[precisions[0]])
    row.update(queries_per_obj=int(batch.coord_in.shape[0]) // bs, step_s_best=min(times[precisions[0]]), step_s_median=step, samples_s=bs / step,
               params=sum(p.numel() for p in model.parameters()), trainable=sum(p.numel() for p in model.parameters() if p.requires_grad))
    if len(precisions) > 1:
        row["per_precision"] = {p: {"step_s_median": statistics.median(t), "speedup_vs_first": step / statistics.median(t)} for p, t in times.items()}
    if not args.synthetic:
        row["pose_collate_vs_train"] = float(row["pose_collate_obj_s"]) / (bs / step)  # type: ignore[arg-type]
    print(json.dumps(row, indent=1))
    if args.json:
        Path(args.json).write_text(json.dumps(row, indent=1))


if __name__ == "__main__":
    main()
