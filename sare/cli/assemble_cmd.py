"""``sare assemble PIECES... --run POINT_DIR | --checkpoint C --out DIR``: reassemble a user's fragments."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from sare.cli.argtypes import int_range, non_negative_float, seed
from sare.progress import PROGRESS_SECONDS

#: the most assemblies ``--samples`` draws and sampling ``--steps`` (each is a full sampling run)
MAX_SAMPLES, MAX_STEPS = 64, 1000


def run(args: argparse.Namespace) -> int:
    from sare.assemble import assemble

    fixed = [n for n in (args.fixed or "").split(",") if n]
    result = assemble(args.pieces, Path(args.checkpoint) if args.checkpoint else None, Path(args.out), args.plugins.registry,
                      refine=args.refine, samples=args.samples, fixed=fixed, seed=args.seed, steps=args.steps,
                      gt=Path(args.gt) if args.gt else None, registrar=args.registrar, no_registrar=args.no_registrar,
                      flow_check=args.flow_check, facet_prior=args.facet_prior, flow_seeds=args.flow_seeds, run=Path(args.run) if args.run else None, force=args.force,
                      progress_seconds=args.progress_seconds)
    print(f"anchor: {result.anchor}; wrote {args.out}/: {', '.join(p.name for p in result.files)}")
    return 0


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser("assemble", help="reassemble fragment files with a trained checkpoint")
    p.add_argument("pieces", nargs="+", help="fragment files (OBJ/PLY/STL, meshes or point clouds) or folders of them")
    p.add_argument("--run", default=None, help="a point folder of `sare run` (runs/<sweep>/<point>): its checkpoint and its eval settings "
                   "(resolved.yaml), which the flags below override")
    p.add_argument("--checkpoint", default=None, help="model.safetensors written by `sare run` (with --run: instead of the point's); "
                   "alone, it runs with the recipe defaults")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--force", action="store_true", help="replace what --out holds (by default a non-empty --out is refused)")
    p.add_argument("--refine", action=argparse.BooleanOptionalAction, default=None,
                   help="SARe-Refine second pass guided by verified subassemblies (default: as the settings say)")
    p.add_argument("--samples", type=int_range(1, MAX_SAMPLES), default=None,
                   help=f"draw N assemblies (at most {MAX_SAMPLES}), keep the most rigid (model-side score; default: as the settings say)")
    p.add_argument("--fixed", default="", help="comma-separated fragment names already in place (pinned, like the anchor)")
    p.add_argument("--steps", type=int_range(1, MAX_STEPS), default=None, help=f"override the settings' sampling steps (at most {MAX_STEPS})")
    p.add_argument("--seed", type=seed, default=0, help="random seed (default 0)")
    p.add_argument("--gt", default=None, help="gt_poses.json of the pieces: also draw the ground truth in preview.png (and gt.glb)")
    p.add_argument("--progress-seconds", type=non_negative_float, default=PROGRESS_SECONDS,
                   help=f"a line saying what runs this often (default {PROGRESS_SECONDS:g})")
    which = p.add_mutually_exclusive_group()
    which.add_argument("--registrar", default=None, help="registrar to use (default: the settings' eval.registrar; see `sare plugins`)")
    which.add_argument("--no-registrar", action="store_true", help="poses from the flow alone")
    p.add_argument("--facet-prior", action=argparse.BooleanOptionalAction, default=None,
                   help="fracture surfaces from how sharply the meshes' faces turn, for pieces broken along a tetrahedral mesh "
                        "(Breaking Bad), always (use: always); --no-facet-prior: never (default: the settings' eval.facet_prior, "
                        "the quickstart's a fallback where the heads' assembly is not confident)")
    p.add_argument("--flow-check", action=argparse.BooleanOptionalAction, default=None,
                   help="the flow checks the registrar's assembly, scaling each fragment's confidence (default: the settings' eval.flow_check)")
    p.add_argument("--flow-seeds", action=argparse.BooleanOptionalAction, default=None,
                   help="the flow's sampled poses seed the registrar's hypotheses, kept where they mate best (default: the settings' eval.flow_seeds)")
    p.set_defaults(func=run)
