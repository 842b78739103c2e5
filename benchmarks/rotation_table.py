"""Markdown table of several evaluations of the same held-out objects: PA with a bootstrap 95 %
interval over objects, PA per fragment count K, seconds per object, and the paired difference
from the first variant on the same objects (bootstrap 95 % interval of the per-object difference).

    python benchmarks/rotation_table.py "flow only" runs/x/point_dir "registrar" runs/y/point_dir ...

Arguments come in pairs: a row label, then a directory holding an evaluator's ``results.jsonl``
and ``summary.json``; the leave-in-place row comes from the first directory's ``baseline_PA``.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from sare.eval.intervals import bootstrap_ci


def _row(label: str, pa: np.ndarray, ks: np.ndarray, klist: list[int], seconds: float | None, reference: np.ndarray | None) -> str:
    lo, hi = bootstrap_ci(pa)
    per_k = " | ".join(f"{100 * pa[ks == k].mean():.1f}" for k in klist)
    sec = f"{seconds:.1f}" if seconds is not None else "–"
    delta = "–"
    if reference is not None:
        dlo, dhi = bootstrap_ci(pa - reference)
        delta = f"{100 * (pa - reference).mean():+.2f} [{100 * dlo:+.1f}, {100 * dhi:+.1f}]"
    return f"| {label} | {100 * pa.mean():.2f} [{100 * lo:.1f}, {100 * hi:.1f}] | {per_k} | {sec} | {delta} |"


def main(args: list[str]) -> None:
    if len(args) % 2:
        sys.exit("rotation_table.py: give LABEL DIRECTORY pairs")
    runs = [(label, Path(directory)) for label, directory in zip(args[::2], args[1::2])]
    first = [json.loads(line) for line in (runs[0][1] / "results.jsonl").read_text().splitlines()]
    ks = np.array([r["K"] for r in first])
    klist = sorted(set(ks.tolist()))
    print("| variant | PA (%) [95 % CI] | " + " | ".join(f"K = {k}" for k in klist) + f" | s / object | Δ PA vs {runs[0][0]} (points) [95 % CI] |")
    print("|---|---:|" + "---:|" * len(klist) + "---:|---:|")
    print(_row("leave in place", np.array([r["baseline_PA"] for r in first]), ks, klist, None, None))
    reference = np.array([r["PA"] for r in first])
    for n, (label, directory) in enumerate(runs):
        rows = [json.loads(line) for line in (directory / "results.jsonl").read_text().splitlines()]
        assert [r["name"] for r in rows] == [r["name"] for r in first], f"{directory} holds other objects"
        summary = json.loads((directory / "summary.json").read_text())
        print(_row(label, np.array([r["PA"] for r in rows]), ks, klist, summary["time_per_object"], reference if n else None))
    print(f"\nn = {len(first)} objects; K = " + ", ".join(f"{k}: {int((ks == k).sum())}" for k in klist))
    families = np.array([r["name"].split("/")[1] if r["name"].count("/") >= 2 else "-" for r in first])
    print("\nPA (%) by family: " + " | ".join(sorted(set(families))))
    for label, directory in runs:
        rows = [json.loads(line) for line in (directory / "results.jsonl").read_text().splitlines()]
        pa = np.array([r["PA"] for r in rows])
        print(f"- {label}: " + ", ".join(f"{f} {100 * pa[families == f].mean():.0f}" for f in sorted(set(families))))


if __name__ == "__main__":
    main(sys.argv[1:])
