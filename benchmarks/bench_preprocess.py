"""Preprocessing throughput (objects/s) for K = 2-20 fragments at M = 1024 and 5120 queries, and
farthest-point sampling: fpsample (compiled, what sare uses) against a vectorised torch loop.

    python benchmarks/bench_preprocess.py [--objects 12]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from sare.data.preprocess import farthest_point_sampling, pose_object, sample_object
from sare.data.sample import collate
from sare.data.shapes import FAMILIES, make_shape
from sare.fragments import Fragment, FragmentSet
from sare.plugins import load_plugins


def torch_fps(points: np.ndarray, count: int) -> np.ndarray:
    x = torch.from_numpy(points)
    chosen = [0]
    dist = ((x - x[0]) ** 2).sum(1)
    for _ in range(count - 1):
        j = int(dist.argmax())
        chosen.append(j)
        dist = torch.minimum(dist, ((x - x[j]) ** 2).sum(1))
    return np.array(chosen)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--objects", type=int, default=12)
    args = parser.parse_args()
    torch.set_num_threads(1)
    reg = load_plugins().registry
    fracturer = reg.build("fracturer", {"name": "voronoi"}, key="bench")
    rng = np.random.default_rng(0)
    sets = []
    begun = time.perf_counter()
    for i in range(args.objects):
        k = int(rng.integers(2, 21))
        mesh = make_shape(FAMILIES[i % len(FAMILIES)], rng)
        parts = fracturer.fracture(mesh, k, seed=i)
        frags = [Fragment(f"p{j}", np.asarray(p.vertices, float), np.asarray(p.faces, np.int64)) for j, p in enumerate(parts)]
        sets.append(FragmentSet(f"o{i}", frags, np.tile(np.eye(4), (k, 1, 1))))
    gen = (time.perf_counter() - begun) / args.objects
    alloc = reg.build("allocator", {"name": "area"}, key="bench")
    print(f"objects: {args.objects}, K = {min(len(s) for s in sets)}-{max(len(s) for s in sets)}; generator {gen:.2f} s/object (shape + fracture)\n")
    print("| M | sample_object (cached stage) obj/s | pose_object + collate obj/s |")
    print("|---:|---:|---:|")
    for m in (1024, 5120):
        t0 = time.perf_counter()
        objs = [sample_object(fs, alloc, m, np.random.default_rng(i), dense_per_query=4) for i, fs in enumerate(sets)]
        t1 = time.perf_counter()
        for i, o in enumerate(objs):
            collate([pose_object(o, np.random.default_rng(i), global_rotation=True, shuffle=True)])
        t2 = time.perf_counter()
        print(f"| {m} | {len(objs) / (t1 - t0):.1f} | {len(objs) / (t2 - t1):.1f} |")
    print("\n| FPS of n from 20 480 points | fpsample (ms) | torch loop (ms) | ratio |")
    print("|---:|---:|---:|---:|")
    pts = np.random.default_rng(1).random((20480, 3)).astype(np.float32)
    for n in (256, 1024, 5120):
        t0 = time.perf_counter()
        farthest_point_sampling(pts, n)
        t1 = time.perf_counter()
        torch_fps(pts, n)
        t2 = time.perf_counter()
        print(f"| {n} | {1e3 * (t1 - t0):.1f} | {1e3 * (t2 - t1):.1f} | {(t2 - t1) / (t1 - t0):.0f}x |")


if __name__ == "__main__":
    main()
