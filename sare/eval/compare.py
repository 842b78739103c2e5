"""SARe-Gen vs SARe-Refine on the same objects (paper Table 4): means over the objects whose
first-pass PA is below a threshold (selected with the ground truth only for reporting; the
refine pass never sees it) and over all objects."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

METRICS = ("PA", "CD", "RMSE_R", "RMSE_T")
SCALE = {"PA": 100.0, "CD": 1e3, "RMSE_R": 1.0, "RMSE_T": 1e2}
HEADER = {"PA": "PA (%)", "CD": "CD (×10⁻³)", "RMSE_R": "RE (°)", "RMSE_T": "TE (×10⁻²)"}


def _rows(path: Path) -> dict[str, dict[str, Any]]:
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    return {f"{r['name']}#{i}": r for i, r in enumerate(rows)}


def refine_comparison(first_pass: Path, refined: Path, threshold: float = 0.95) -> dict[str, Any]:
    """Compare two ``results.jsonl`` files of the same objects (same order)."""
    gen, ref = _rows(first_pass), _rows(refined)
    if gen.keys() != ref.keys():
        raise ValueError(f"{first_pass} and {refined} list different objects")
    out: dict[str, Any] = {}
    hard = [k for k in gen if gen[k]["PA"] < threshold]
    for label, keys in ((f"first-pass PA < {threshold:.0%}", hard), ("all", list(gen))):
        if not keys:
            out[label] = {"n": 0}
            continue
        g = {m: float(np.mean([gen[k][m] for k in keys])) for m in METRICS}
        r = {m: float(np.mean([ref[k][m] for k in keys])) for m in METRICS}
        improved = sum(ref[k]["PA"] > gen[k]["PA"] for k in keys)
        out[label] = {"n": len(keys), "SARe-Gen": g, "SARe-Refine": r, "delta": {m: r[m] - g[m] for m in METRICS}, "improved": improved}
    return out


def markdown(comparison: dict[str, Any]) -> str:
    lines = []
    for label, block in comparison.items():
        lines.append(f"### {label} (n = {block['n']})\n")
        if not block["n"]:
            lines.append("no objects\n")
            continue
        lines.append("| method | " + " | ".join(HEADER[m] for m in METRICS) + " |")
        lines.append("|---|" + "---:|" * len(METRICS))
        for name in ("SARe-Gen", "SARe-Refine", "delta"):
            cells = [f"{block[name][m] * SCALE[m]:+.2f}" if name == "delta" else f"{block[name][m] * SCALE[m]:.2f}" for m in METRICS]
            lines.append(f"| {'Δ' if name == 'delta' else name} | " + " | ".join(cells) + " |")
        lines.append(f"\nPA improved on {block['improved']} of {block['n']} objects.\n")
    return "\n".join(lines)
