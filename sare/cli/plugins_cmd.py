"""``sare plugins``: every registered component (and plugins that failed to load).

The table is made for an 80-column terminal: kind and name never wrap (the kind is named once per
group), the description takes the width that is left, and only a component that is not built in
names where it comes from (the built-ins' distribution and version are in the title)."""

from __future__ import annotations

import argparse
import json
from typing import Any

from sare.plugins import SELF_DIST, canonical_name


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
    from rich import box
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    builtin = sorted({r["version"] for r in rows if canonical_name(r["version"].split(" ")[0]) == SELF_DIST})
    title = "sare components" + (f" (built-in: {', '.join(builtin)})" if builtin else "")
    table = Table(title=title, box=box.SIMPLE_HEAD, pad_edge=False)
    table.add_column("kind", no_wrap=True)
    table.add_column("name", no_wrap=True)
    table.add_column("description", ratio=1, overflow="fold")
    previous = None
    for r in rows:
        if previous is not None and r["kind"] != previous:
            table.add_section()
        origin = "" if r["version"] in builtin else f" [dim](from {r['version']})[/dim]"
        table.add_row(r["kind"] if r["kind"] != previous else "", r["name"], escape(r["description"]) + origin)
        previous = r["kind"]
    console = Console()
    console.print(table)
    for b in broken:
        console.print(f"[red]plugin '{b['plugin']}' ({b['distribution']}) failed to load:[/red] {b['error']}")
    return 0


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser("plugins", help="list registered components")
    p.add_argument("--json", action="store_true", help="print a JSON list of {kind, name, provider, version}")
    p.set_defaults(func=run)
