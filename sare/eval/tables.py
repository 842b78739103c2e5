"""Result tables: an aggregate (:func:`sare.eval.metrics.aggregate`) as Markdown in the papers'
display units, or as CSV in raw units."""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Mapping
from typing import Any

from sare.eval.metrics import VARIANT, legend

#: (column title, multiplier) of each metric in printed tables
DISPLAY: dict[str, tuple[str, float]] = {
    "PA": ("PA (%)", 100.0),
    "CD": ("CD (×10⁻³)", 1e3),
    "RMSE_R": ("RMSE(R) (°)", 1.0),
    "RMSE_T": ("RMSE(T) (×10⁻²)", 1e2),
    "RE": ("RE (°)", 1.0),
    "TE": ("TE (×10⁻²)", 1e2),
}

#: the structure heads' metrics (keys of :func:`sare.eval.metrics.structure_metrics`) and their column titles
STRUCTURE_TITLES = {
    "fracture_AUROC": "fracture AUROC",
    "fracture_F1": "fracture F1@0.5",
    "contact_AP": "contact AP",
    "contact_F1": "contact F1@0.5",
}


def _fmt(value: float, scale: float) -> str:
    return "nan" if math.isnan(value) else f"{value * scale:.2f}"


def _interval(g: Mapping[str, Any]) -> str:
    lo, hi = g.get("PA_lo", math.nan), g.get("PA_hi", math.nan)
    return "nan" if math.isnan(lo) else f"{lo * 100:.1f}–{hi * 100:.1f}"


def repeated_groups(groups: Mapping[str, Mapping[str, Any]]) -> dict[str, str]:
    """Groups that hold exactly the objects of a wider group, mapped to it: a bucket with as many
    objects as its ``all`` (``"K 2-20"`` when every K <= 20), a subset's ``all`` that is the whole
    split. Buckets and subsets are subsets of their ``all``, so equal counts mean equal members."""
    out: dict[str, str] = {}
    for label, g in groups.items():
        wider = ("all" if label != "all" else None) if label.endswith("all") else label[: label.rfind("K ")] + "all"
        if wider in groups and groups[wider]["n"] == g["n"]:
            out[label] = wider
    return out


def markdown_table(agg: Mapping[str, Any], structure: Mapping[str, Mapping[str, Any]] | None = None) -> str:
    """The aggregate as a Markdown table in the papers' display units, titled with its protocol
    and how it is measured (:data:`VARIANT`); the PA column is followed by its 95 % interval.
    ``structure`` (:func:`structure_metrics`) adds the structure heads' table. A group holding the
    same objects as a wider one (:func:`repeated_groups`) is named once under the table, not repeated."""
    metrics = agg["metrics"]
    head = ["group", "n", DISPLAY["PA"][0], "PA 95 % CI", *(DISPLAY[m][0] for m in metrics if m != "PA")]
    lines = [
        f"Protocol: {agg['protocol']} ({VARIANT[agg['protocol']]})",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "|".join(["---"] + ["---:"] * (len(head) - 1)) + "|",
    ]
    repeated = repeated_groups(agg["groups"])
    for label, g in agg["groups"].items():
        if label in repeated:
            continue
        cells = [label, str(g["n"]), _fmt(g["PA"], 100.0), _interval(g), *(_fmt(g[m], DISPLAY[m][1]) for m in metrics if m != "PA")]
        lines.append("| " + " | ".join(cells) + " |")
    if repeated:
        lines += ["", "Same objects as a row above, not repeated: " + ", ".join(f"{k} = {v}" for k, v in repeated.items()) + "."]
    lines += ["", legend(str(agg["protocol"]))]
    if structure:
        lines += ["", "Structure heads (pooled over the group's queries / fragment pairs; threshold 0.5 for F1)", "",
                  "| group | n | " + " | ".join(STRUCTURE_TITLES.values()) + " |",
                  "|---|---:|" + "---:|" * len(STRUCTURE_TITLES)]
        for label, g in structure.items():
            if label in repeated:
                continue
            lines.append(f"| {label} | {g['n']} | " + " | ".join(_fmt(g[m], 1.0) for m in STRUCTURE_TITLES) + " |")
    return "\n".join(lines) + "\n"


def write_csv(agg: Mapping[str, Any], path: str | os.PathLike) -> None:
    """Write the aggregate as CSV in raw units (columns: protocol, group, n, metrics..., PA_lo, PA_hi)."""
    metrics = [*agg["metrics"], "PA_lo", "PA_hi"]
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(["protocol", "group", "n", *metrics])
        for label, g in agg["groups"].items():
            w.writerow([agg["protocol"], label, g["n"], *(repr(g.get(m, math.nan)) for m in metrics)])
