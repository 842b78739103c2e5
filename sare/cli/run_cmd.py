"""``sare run`` (a recipe or sweep: data, train, eval, table) and ``sare config`` (the resolved recipe).

    sare run RECIPE [key=value ...] [-m key=a,b ...] [--dry-run] [--jobs N]
    sare config RECIPE [key=value ...]
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any


def _run(args: argparse.Namespace) -> int:
    from sare.config import load_recipe
    from sare.paths import check_out_dir
    from sare.sweep import run

    recipe = load_recipe(args.recipe, args.overrides)
    check_out_dir(Path(str(recipe.run.out)) / str(recipe.run.name), "run.out/run.name")  # before any stage runs
    sweep_dir = run(args.recipe, args.overrides, args.multi, dry_run=args.dry_run, jobs=args.jobs, plugins=args.plugins)
    if not args.dry_run and (sweep_dir / "results.md").is_file():
        print(f"results: {sweep_dir / 'results.md'}")
    return 0


def _config(args: argparse.Namespace) -> int:
    from sare.config import load_recipe, to_yaml
    from sare.sweep import validate
    from sare.sweep_points import expand

    recipe = load_recipe(args.recipe, args.overrides)
    validate(expand(recipe), args.plugins.registry, data=False)  # component names and keys, as `sare run --dry-run` checks them
    print(to_yaml(recipe), end="")
    return 0


def _jobs(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError("--jobs must be >= 1")
    return value


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser("run", help="run a recipe: generate data, train, evaluate (every sweep point)")
    p.add_argument("recipe", help="recipe YAML (e.g. recipes/quickstart.yaml)")
    p.add_argument("overrides", nargs="*", help="recipe overrides key=value (e.g. train.max_steps=100)")
    p.add_argument("-m", "--multi", action="append", default=[], metavar="KEY=A,B",
                   help="sweep KEY over comma-separated values (repeatable; adds to the recipe's sweep:)")
    p.add_argument("--dry-run", action="store_true", help="list the points and validate every component; run nothing")
    p.add_argument("--jobs", type=_jobs, default=None, help="points run in parallel (default: run.jobs)")
    p.set_defaults(func=_run)

    c = subparsers.add_parser("config", help="print the resolved recipe (base chain and overrides applied)")
    c.add_argument("recipe", help="recipe YAML")
    c.add_argument("overrides", nargs="*", help="recipe overrides key=value")
    c.set_defaults(func=_config)
