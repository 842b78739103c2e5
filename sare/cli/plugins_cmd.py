"""``sare plugins``: every registered component (and plugins that failed to load)."""

from __future__ import annotations

import argparse
import json
from typing import Any


def run(args: argparse.Namespace) -> int:
    plugins = args.plugins
    rows = [
        {"kind": e.kind, "name": e.name, "provider": e.provider, "version": e.version,
         "implementation": e.implementation, "description": e.description}
        for e in plugins.registry
    ]
    broken = [{"plugin": p.name, "distribution": p.dist, "error": p.error} for p in plugins.info.values() if p.error]
    if args.json:
        print(json.dumps(rows, indent=1))
        return 0
    from rich.console import Console
    from rich.table import Table

    table = Table(title="sare components")
    for col in ("kind", "name", "provider", "version", "description"):
        table.add_column(col)
    for r in rows:
        table.add_row(r["kind"], r["name"], r["provider"], r["version"], r["description"])
    console = Console()
    console.print(table)
    for b in broken:
        console.print(f"[red]plugin '{b['plugin']}' ({b['distribution']}) failed to load:[/red] {b['error']}")
    return 0


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser("plugins", help="list registered components")
    p.add_argument("--json", action="store_true", help="print a JSON list of {kind, name, provider, version}")
    p.set_defaults(func=run)
