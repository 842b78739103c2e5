"""``sare report RUN_DIR``: rebuild a sweep's results.md, results.csv and plots from its point dirs."""

from __future__ import annotations

import argparse
from typing import Any


def _report(args: argparse.Namespace) -> int:
    from sare.report import build_report, print_table

    md, csv, plots = build_report(args.run_dir)
    print_table(args.run_dir)
    print(f"wrote {md}, {csv}, " + ", ".join(str(p) for p in plots))
    return 0


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser("report", help="rebuild the table and plots of a run directory")
    p.add_argument("run_dir", help="a sweep directory (<run.out>/<run.name>)")
    p.set_defaults(func=_report)
