"""``sare run`` (a recipe or sweep: data, train, eval, table) and ``sare config`` (the resolved recipe).

    sare run RECIPE [key=value ...] [-m key=a,b ...] [--dry-run] [--jobs N] [--force [POINT ...]] [--smoke]
    sare config RECIPE [key=value ...]

Overrides may stand anywhere after the recipe, before or after the flags (the command line
collects every ``key=value`` argument, :func:`sare.cli.main.main`).
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path
from typing import Any

from sare.errors import ConfigError

#: ``{name:pointnet}``: a key glued to its value in a YAML flow mapping (YAML reads the one key
#: ``name:pointnet`` with no value)
_GLUED = re.compile(r"[{,]\s*[\w.-]+:(?=[^\s/\\])")


def check_flow_mappings(items: list[str], origin: str = "override") -> None:
    """A ``key={a:b}`` argument is one line naming YAML's flow-mapping rule, not a confusing
    error about a key called ``a:b``."""
    for item in items:
        key, _, value = item.partition("=")
        if value.lstrip().startswith(("{", "[")) and _GLUED.search(value):
            fixed = re.sub(r"([{,]\s*[\w.-]+):(?=[^\s/\\])", r"\1: ", value)
            raise ConfigError(f"{origin} '{item}': in a YAML flow mapping a colon needs a space after it ({{name: pointnet}}, "
                              f"not {{name:pointnet}}); write {key}='{fixed}' (quoted for the shell)")


def split_forced(forced: list[str] | None, overrides: list[str]) -> list[str] | None:
    """``--force`` takes the point labels after it; recipe overrides that follow it (a dotted key
    before ``=``: point labels name a key's last part) move to ``overrides``."""
    if forced is None:
        return None
    labels = []
    for item in forced:
        (overrides if "." in item.partition("=")[0] and "=" in item else labels).append(item)
    return labels


def _run(args: argparse.Namespace) -> int:
    from sare.config import load_recipe
    from sare.paths import check_out_dir
    from sare.sweep import run, with_profile

    forced = split_forced(args.force, args.overrides)
    check_flow_mappings(args.overrides)
    check_flow_mappings(args.multi, "-m")
    recipe = load_recipe(args.recipe, with_profile(args.recipe, args.overrides, args.smoke, args.plugins.registry))
    check_out_dir(Path(str(recipe.run.out)) / str(recipe.run.name), "run.out/run.name")  # before any stage runs
    sweep_dir = run(args.recipe, args.overrides, args.multi, dry_run=args.dry_run, jobs=args.jobs, plugins=args.plugins, forced=forced,
                    smoke=args.smoke)
    if not args.dry_run and (sweep_dir / "results.md").is_file():
        print(f"results: {sweep_dir / 'results.md'}")
    return 0


def _config(args: argparse.Namespace) -> int:
    from sare.config import load_recipe, to_yaml
    from sare.sweep import validate
    from sare.sweep_points import expand

    check_flow_mappings(args.overrides)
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
    p.add_argument("--force", nargs="*", default=None, metavar="POINT",
                   help="train and evaluate these points again (labels as --dry-run lists them; none given: every point), "
                        "with the points sharing their trainings")
    p.add_argument("--smoke", action="store_true",
                   help="the smoke profile: every point in seconds (a few objects and steps, no regrouping), under <run.out>/smoke")
    p.set_defaults(func=_run, takes_overrides=True)

    c = subparsers.add_parser("config", help="print the resolved recipe (base chain and overrides applied)")
    c.add_argument("recipe", help="recipe YAML")
    c.add_argument("overrides", nargs="*", help="recipe overrides key=value")
    c.set_defaults(func=_config, takes_overrides=True)
