"""Generator time per object (one fracture) by piece count, over the shape families.

    python benchmarks/bench_generate.py [--objects 8] [--fracturer voronoi]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from sare.data.shapes import FAMILIES, make_shape
from sare.plugins import load_plugins

BUCKETS = ((2, 5), (6, 10), (11, 20), (2, 20))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects", type=int, default=8, help="objects per bucket (families round-robin)")
    parser.add_argument("--fracturer", default="voronoi")
    args = parser.parse_args()
    fracturer = load_plugins().registry.build("fracturer", {"name": args.fracturer}, key="fracturer")
    print(f"fracturer={args.fracturer}, {args.objects} objects per row, shape + fracture + nothing written")
    print(f"{'K':>7} | {'s/object mean':>13} | {'min':>6} | {'max':>6} | {'faces/object':>12}")
    for lo, hi in BUCKETS:
        times, faces = [], []
        for i in range(args.objects):
            rng = np.random.default_rng([lo, i])
            k = int(rng.integers(lo, hi + 1))
            start = time.perf_counter()
            mesh = make_shape(FAMILIES[i % len(FAMILIES)], rng)
            pieces = fracturer.fracture(mesh, k, seed=i)
            times.append(time.perf_counter() - start)
            faces.append(sum(len(p.faces) for p in pieces))
        print(f"{lo:>3}-{hi:<3} | {np.mean(times):>13.3f} | {min(times):>6.3f} | {max(times):>6.3f} | {int(np.mean(faces)):>12}")


if __name__ == "__main__":
    main()
