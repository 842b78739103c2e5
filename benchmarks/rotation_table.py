"""Markdown table of several evaluations of the same held-out objects: PA with a bootstrap 95 %
interval over objects, PA per fragment count K, seconds per object, and the paired difference
from the first variant on the same objects (bootstrap 95 % interval of the per-object difference).

    python benchmarks/rotation_table.py "flow only" runs/x/point_dir "registrar" runs/y/point_dir ...
    python benchmarks/rotation_table.py --hard 0.95 "Gen" runs/a/dir+runs/b/dir "Refine" runs/c/dir+runs/d/dir
    python benchmarks/rotation_table.py --bottom 0.333 "Gen" runs/a/dir "Refine" runs/c/dir

Arguments come in pairs: a row label, then a directory holding an evaluator's ``results.jsonl``
and ``summary.json``; the leave-in-place row comes from the first directory's ``baseline_PA``.
Directories joined by ``+`` are pooled: one row over the objects of all of them (evaluations of
one checkpoint on several held-out sets). ``--hard P`` keeps only the objects the first row
scores below P (SARe-Refine's "hard cases"); ``--bottom F`` the fraction F of them it scores
lowest (ties in the order of the rows). Intervals resample whole objects (the fractures of one
object together: :func:`sare.eval.intervals.bootstrap_ci`); pooled sets' objects stay apart.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from sare.eval.intervals import bootstrap_ci, object_of


def _row(label: str, pa: np.ndarray, ks: np.ndarray, klist: list[int], seconds: float | None, reference: np.ndarray | None,
         groups: list[str]) -> str:
    lo, hi = bootstrap_ci(pa, groups=groups)
    per_k = " | ".join(f"{100 * pa[ks == k].mean():.1f}" for k in klist)
    sec = f"{seconds:.1f}" if seconds is not None else "–"
    delta = "–"
    if reference is not None:
        dlo, dhi = bootstrap_ci(pa - reference, groups=groups)
        delta = f"{100 * (pa - reference).mean():+.2f} [{100 * dlo:+.1f}, {100 * dhi:+.1f}]"
    return f"| {label} | {100 * pa.mean():.2f} [{100 * lo:.1f}, {100 * hi:.1f}] | {per_k} | {sec} | {delta} |"


def _load(spec: str) -> tuple[list[dict], float]:
    """Per-object rows of one or several ``+``-joined evaluation directories, and their mean
    seconds per object."""
    rows: list[dict] = []
    seconds = 0.0
    for index, directory in enumerate(Path(part) for part in spec.split("+")):
        part = [{**json.loads(line), "set": index} for line in (directory / "results.jsonl").read_text().splitlines()]
        rows += part
        seconds += json.loads((directory / "summary.json").read_text())["time_per_object"] * len(part)
    return rows, seconds / len(rows)


def main(args: list[str]) -> None:
    hard = bottom = None
    if args[:1] == ["--hard"]:
        hard, args = float(args[1]), args[2:]
    elif args[:1] == ["--bottom"]:
        bottom, args = float(args[1]), args[2:]
    if len(args) % 2 or not args:
        sys.exit("rotation_table.py: give [--hard P | --bottom F] LABEL DIRECTORY pairs")
    runs = [(label, _load(spec)) for label, spec in zip(args[::2], args[1::2])]
    pa0 = [r["PA"] for r in runs[0][1][0]]
    keep = [hard is None or pa < hard for pa in pa0]
    if bottom is not None:
        lowest = set(sorted(range(len(pa0)), key=lambda i: pa0[i])[: round(bottom * len(pa0))])
        keep = [i in lowest for i in range(len(pa0))]
    runs = [(label, ([r for r, k in zip(rows, keep) if k], seconds)) for label, (rows, seconds) in runs]
    first = runs[0][1][0]
    ks = np.array([r["K"] for r in first])
    klist = sorted(set(ks.tolist()))
    print("| variant | PA (%) [95 % CI] | " + " | ".join(f"K = {k}" for k in klist) + f" | s / object | Δ PA vs {runs[0][0]} (points) [95 % CI] |")
    print("|---|---:|" + "---:|" * len(klist) + "---:|---:|")
    groups = [f"{r['set']}:{object_of(r['name'])}" for r in first]  # one name in two held-out sets is two objects
    print(_row("leave in place", np.array([r["baseline_PA"] for r in first]), ks, klist, None, None, groups))
    reference = np.array([r["PA"] for r in first])
    for n, (label, (rows, seconds)) in enumerate(runs):
        assert [r["name"] for r in rows] == [r["name"] for r in first], f"row {label!r} holds other objects"
        print(_row(label, np.array([r["PA"] for r in rows]), ks, klist, seconds, reference if n else None, groups))
    chosen = f" scored below {hard:g} by the first row" if hard is not None else ""
    chosen = f", the {bottom:g} the first row scores lowest" if bottom is not None else chosen
    print(f"\nn = {len(first)} fractures of {len(set(groups))} objects{chosen}; K = " + ", ".join(f"{k}: {int((ks == k).sum())}" for k in klist))
    families = np.array([r["name"].split("/")[1] if r["name"].count("/") >= 2 else "-" for r in first])
    print("\nPA (%) by family: " + " | ".join(sorted(set(families))))
    for label, (rows, _) in runs:
        pa = np.array([r["PA"] for r in rows])
        print(f"- {label}: " + ", ".join(f"{f} {100 * pa[families == f].mean():.0f}" for f in sorted(set(families))))


if __name__ == "__main__":
    main(sys.argv[1:])
