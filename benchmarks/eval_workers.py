"""Registrar worker processes: seconds for one batch of held-out objects registered in one process,
in plainly spawned workers (each starting BLAS and torch with one thread per core) and in
``sare.workers.process_pool`` workers (each capped at its share of the cores); the three must give
identical poses.

    python benchmarks/eval_workers.py runs/_train/<key>/model.safetensors [--objects 8] [--workers 2]

Prints a markdown table (seconds, ratio to one process); run it on an otherwise idle machine.
"""

from __future__ import annotations

import multiprocessing
import sys
import time
from concurrent.futures import Executor, ProcessPoolExecutor
from contextlib import nullcontext
from pathlib import Path

import numpy as np
import torch

from sare.data.sample import collate
from sare.inference import Pipeline, infer
from sare.workers import process_pool, threads_per_worker

sys.path.insert(0, str(Path(__file__).parent))
from heads_by_time import held_out_parser, load_held_out  # noqa: E402


def main() -> None:
    ap = held_out_parser(__doc__.splitlines()[0], objects=8)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_intermixed_args()
    model, registry, recipe, dataset = load_held_out(args)
    e = recipe.eval
    sampler = registry.build("sampler", e.sampler, key="eval.sampler")
    registrar = registry.build("registrar", e.registrar, key="eval.registrar")
    indices = list(range(min(args.objects, len(dataset))))
    samples = [dataset.get(i) for i in indices]
    batch = collate(samples)
    sets = [dataset.reader.read(dataset.items[i]) for i in indices]
    modes = {
        "one process": lambda: nullcontext(),
        f"{args.workers} spawned workers, default threads": lambda: ProcessPoolExecutor(args.workers, mp_context=multiprocessing.get_context("spawn")),
        f"{args.workers} workers, {threads_per_worker(args.workers)} thread(s) each (process_pool)": lambda: process_pool(args.workers),
    }
    rows, reference = [], None
    for name, make in modes.items():
        with make() as pool, torch.no_grad():
            executor: Executor | None = pool
            pipeline = Pipeline(sampler, registrar=registrar, structure_time=float(e.structure_time), executor=executor,
                                surface_head=model.surface_head if bool(e.surface_head) else None)
            begun = time.perf_counter()
            outcomes, _ = infer(model, batch, samples, pipeline, seed=0, indices=indices, fragment_sets=sets)
            seconds = time.perf_counter() - begun
        poses = np.concatenate([np.concatenate([o.rotations.reshape(-1), o.translations.reshape(-1)]) for o in outcomes])
        if reference is None:
            reference = poses
        rows.append((name, seconds, bool(np.array_equal(poses, reference))))
    print(f"| registrar processes ({len(indices)} objects) | s | vs one process | same poses |\n|---|---:|---:|---|")
    for name, seconds, same in rows:
        print(f"| {name} | {seconds:.1f} | {seconds / rows[0][1]:.2f} | {'yes' if same else 'NO'} |")


if __name__ == "__main__":
    main()
