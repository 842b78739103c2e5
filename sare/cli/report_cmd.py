"""``sare report RUN_DIR [--baseline POINT]``: rebuild a sweep's results.md, results.csv and plots
from its point dirs; ``--baseline`` adds each point's paired PA difference against that point."""

from __future__ import annotations

import argparse
from typing import Any


def _report(args: argparse.Namespace) -> int:
    from sare.report import build_report, print_table

    md, csv, plots = build_report(args.run_dir, args.baseline)
    print_table(args.run_dir, args.baseline)
    print(f"wrote {md}, {csv}, " + ", ".join(str(p) for p in plots))
    return 0


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser("report", help="rebuild the table and plots of a run directory")
    p.add_argument("run_dir", help="a sweep directory (<run.out>/<run.name>)")
    p.add_argument("--baseline", metavar="POINT", default=None,
                   help="a point label: add each point's PA minus this point's on the same fractures, with a paired bootstrap 95%% interval")
    p.set_defaults(func=_report)
