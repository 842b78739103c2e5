"""Registrar on held-out fractures with ground-truth or no structure labels (no model needed).

    python benchmarks/registrar_calibration.py --root data/quickstart [--labels oracle_pairs|oracle|none] [--limit N]

Prints PA (GARF threshold) per object and overall: the upper bound of the registrar when the
structure heads are perfect, told which samples touch which neighbour (``oracle_pairs``) or only
which samples are fracture surface (``oracle``), and the registrar without learned structure
(``none``: every sample fracture, every pair in contact).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import yaml

from sare.data.dataset import FragmentDataset, PrepConfig, object_rng
from sare.eval.evaluator import score_sample
from sare.plugins import load_plugins
from sare.registrar_inputs import (
    REGISTRATION_STREAM,
    constant_probability,
    densify,
    fracture_of,
    input_frame_surfaces,
    oracle_partner,
    oracle_probability,
)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--root", default="data/quickstart")
    ap.add_argument("--labels", choices=["oracle_pairs", "oracle", "none"], default="oracle")
    ap.add_argument("--limit", type=int, default=None)
    ap.add_argument("--points", type=int, default=3000)
    ap.add_argument("--band", type=float, default=0.03)
    ap.add_argument("--extra", type=int, default=2000, help="extra samples on likely fracture faces")
    ap.add_argument("--set", nargs="*", default=[], help="registrar parameters k=v")
    args = ap.parse_args()
    registry = load_plugins().registry
    reader = registry.build("reader", {"name": "breaking_bad", "root": args.root, "split": "val", "subset": "everyday", "min_parts": 2, "max_parts": 5}, key="reader")
    alloc = registry.build("allocator", {"name": "area", "min_per_part": 16}, key="allocator")
    ds = FragmentDataset(reader, alloc, PrepConfig(queries=128, max_parts=5), train=False, global_rotation=False, part_rotation=True)
    params = {key: yaml.safe_load(value) for key, value in (kv.split("=", 1) for kv in args.set)}
    registrar = registry.build("registrar", {"name": "fracture_match", **params}, key="registrar")
    pas, times, fams = [], [], {}
    for index in range(len(ds) if args.limit is None else min(args.limit, len(ds))):
        s = ds.get(index)
        fs = reader.read(ds.items[index])
        rng = object_rng(0, REGISTRATION_STREAM, index)
        surfaces = input_frame_surfaces(fs, s, args.points, rng)
        k = len(surfaces)
        partner = oracle_partner(s, surfaces, args.band) if args.labels == "oracle_pairs" else None
        if partner is not None:
            field, contact = fracture_of(partner), s.contact
        elif args.labels == "oracle":
            field, contact = oracle_probability(s, surfaces, args.band), s.contact
        else:
            field, contact = constant_probability(), np.ones((k, k))
        surfaces, probs = densify(fs, s, surfaces, field, args.extra, rng)
        partners = None if partner is None else [partner(i, surf.points) for i, surf in enumerate(surfaces)]
        t0 = time.perf_counter()
        reg = registrar.register(surfaces, probs, contact, s.anchor, seed=index, partner_prob=partners)
        times.append(time.perf_counter() - t0)
        m, _, _ = score_sample(s, reg.rotations, reg.translations, "garf")
        pas.append(m["PA"])
        fam = ds.items[index].split("/")[1]
        fams.setdefault(fam, []).append(m["PA"])
        kept = sum(e.kept for e in reg.edges)
        print(f"{ds.items[index]:55s} K={k} PA={m['PA']:.3f} placed={int(reg.placed.sum())} kept={kept} conf={np.round(reg.confidence, 2).tolist()} {times[-1]:.1f}s", flush=True)
    print(f"PA {100 * np.mean(pas):.2f} % over {len(pas)} objects, {np.mean(times):.2f} s/object")
    print({f: round(100 * float(np.mean(v)), 1) for f, v in sorted(fams.items())})


if __name__ == "__main__":
    main()
