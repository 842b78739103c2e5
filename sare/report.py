"""Sweep tables and plots from the point directories of a run (``sare report RUN_DIR``).

Each point directory holding ``summary.json`` and ``resolved.yaml`` is one row, so a partial
sweep simply has fewer rows. The swept keys come from ``sweep.json`` (written by
:func:`sare.sweep.run`), else from the recipe keys whose values differ between points.
Tables use the papers' display units, named in the column titles: PA in %, CD ×10⁻³,
rotation errors in degrees, translation errors ×10⁻².
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from sare.config import format_value
from sare.errors import SareError
from sare.eval.metrics import DISPLAY, METRICS

#: ASCII unit suffixes of the CSV columns (same scaling as the Markdown table)
CSV_UNITS = {"PA": "pct", "CD": "x1e-3", "RMSE_R": "deg", "RMSE_T": "x1e-2", "RE": "deg", "TE": "x1e-2"}


@dataclass
class PointResult:
    label: str
    values: dict[str, Any]  # swept key -> value at this point
    summary: dict[str, Any]

    def group(self, name: str) -> dict[str, Any] | None:
        return self.summary["overall"] if name == "all" else self.summary.get("buckets", {}).get(name)


def _select(tree: Any, dotted: str) -> Any:
    for part in dotted.split("."):
        tree = tree.get(part) if isinstance(tree, dict) else None
    return tree


def _leaves(tree: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(tree, dict) and tree and not ("name" in tree and prefix):
        out: dict[str, Any] = {}
        for k, v in tree.items():
            out.update(_leaves(v, f"{prefix}.{k}" if prefix else str(k)))
        return out
    return {prefix: tree}


def load_points(sweep_dir: str | Path) -> tuple[list[str], list[PointResult]]:
    """The swept keys and one result per finished point, in sweep order."""
    sweep_dir = Path(sweep_dir)
    if not sweep_dir.is_dir():
        raise SareError(f"run directory not found: {sweep_dir}")
    meta_path = sweep_dir / "sweep.json"
    meta = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
    order = [p["label"] for p in meta.get("points", [])]
    found = {d.name: d for d in sweep_dir.iterdir() if (d / "summary.json").is_file() and (d / "resolved.yaml").is_file()}
    labels = [lab for lab in order if lab in found] + sorted(set(found) - set(order))
    recipes = {lab: yaml.safe_load((found[lab] / "resolved.yaml").read_text())["recipe"] for lab in labels}
    if "axes" in meta:
        keys = list(meta["axes"])
    else:
        flat = [_leaves(r) for r in recipes.values()]
        keys = [k for k in (flat[0] if flat else {}) if any(json.dumps(f.get(k), sort_keys=True) != json.dumps(flat[0][k], sort_keys=True) for f in flat)]
    points = [
        PointResult(lab, {k: _select(recipes[lab], k) for k in keys}, json.loads((found[lab] / "summary.json").read_text()))
        for lab in labels
    ]
    return keys, points


def bucket_names(points: list[PointResult]) -> list[str]:
    """Fragment-count buckets present in any summary (``K lo-hi``), in first-seen order."""
    names: list[str] = []
    for p in points:
        names += [b for b in p.summary.get("buckets", {}) if b.startswith("K ") and b not in names]
    return names


def metric_names(points: list[PointResult]) -> list[str]:
    names: list[str] = []
    for p in points:
        names += [m for m in METRICS.get(p.summary.get("protocol", "garf"), ()) if m not in names]
    return names


def _cell(group: dict[str, Any] | None, metric: str) -> float | None:
    if group is None or metric not in group or group[metric] is None or math.isnan(float(group[metric])):
        return None
    return float(group[metric]) * DISPLAY[metric][1]


def table(sweep_dir: str | Path) -> tuple[list[str], list[str], list[list[Any]]]:
    """(Markdown column titles, CSV column names, rows of values in display units; None = empty)."""
    keys, points = load_points(sweep_dir)
    metrics, buckets = metric_names(points), bucket_names(points)
    md_cols, csv_cols = ["point", *keys, "n"], ["point", *keys, "n"]
    for group in ["all", *buckets]:
        suffix = "" if group == "all" else f" [{group}]"
        md_cols += [DISPLAY[m][0] + suffix for m in metrics]
        csv_cols += [f"{m}_{CSV_UNITS[m]}" + ("" if group == "all" else f"@{group.replace(' ', '')}") for m in metrics]
    md_cols += ["PA if left in place (%)", "time/obj (s)", "parameters"]
    csv_cols += ["baseline_PA_pct", "time_per_object_s", "parameters"]
    rows = []
    for p in points:
        row: list[Any] = [p.label, *(format_value(p.values[k]) for k in keys), p.summary["overall"].get("n")]
        for group in ["all", *buckets]:
            row += [_cell(p.group(group), m) for m in metrics]
        baseline = p.summary.get("baseline_PA")
        row += [None if baseline is None else 100 * baseline, p.summary.get("time_per_object"), p.summary.get("parameters")]
        rows.append(row)
    return md_cols, csv_cols, rows


def _text(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.3f}" if abs(value) < 1 else f"{value:.2f}"
    return str(value)


def write_tables(sweep_dir: Path) -> tuple[Path, Path]:
    md_cols, csv_cols, rows = table(sweep_dir)
    protocols = sorted({p.summary.get("protocol", "?") for p in load_points(sweep_dir)[1]})
    lines = [f"# {sweep_dir.name}", "", f"Protocol: {', '.join(protocols) or '-'}; {len(rows)} points.", "",
             "| " + " | ".join(md_cols) + " |", "|" + "|".join("---" if i == 0 else "---:" for i in range(len(md_cols))) + "|"]
    lines += ["| " + " | ".join(_text(v) for v in r) + " |" for r in rows]
    md = sweep_dir / "results.md"
    md.write_text("\n".join(lines) + "\n")
    out = sweep_dir / "results.csv"
    with out.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(csv_cols)
        writer.writerows([["" if v is None else v for v in r] for r in rows])
    return md, out


# -- plots -----------------------------------------------------------------------------------
def _numeric(values: list[Any]) -> bool:
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)


def _axis_plot(keys: list[str], points: list[PointResult], key: str, buckets: list[str], path: Path) -> Path:
    import matplotlib.pyplot as plt

    xs: list[Any] = []
    for p in points:
        if json.dumps(p.values[key], sort_keys=True) not in [json.dumps(x, sort_keys=True) for x in xs]:
            xs.append(p.values[key])
    others = [k for k in keys if k != key]
    series: dict[str, dict[str, float | None]] = {}  # series -> x label -> PA
    for p in points:
        x = format_value(p.values[key])
        if others:
            name = ", ".join(f"{k.split('.')[-1]}={format_value(p.values[k])}" for k in others)
            series.setdefault(name, {})[x] = _cell(p.group("all"), "PA")
        else:
            for group in ["all", *buckets]:
                series.setdefault("PA all" if group == "all" else f"PA {group}", {})[x] = _cell(p.group(group), "PA")
    labels = [format_value(x) for x in xs]
    fig, ax = plt.subplots(figsize=(6, 4))
    if _numeric(xs):
        for name, ys in series.items():
            pts = [(x, ys[lab]) for x, lab in zip(xs, labels, strict=True) if ys.get(lab) is not None]
            ax.plot([a for a, _ in pts], [b for _, b in pts], marker="o", label=name)
        ax.set_xticks(xs)
    else:
        width = 0.8 / max(1, len(series))
        for j, (name, ys) in enumerate(series.items()):
            ax.bar([i + (j - (len(series) - 1) / 2) * width for i in range(len(labels))],
                   [ys.get(lab) or 0.0 for lab in labels], width, label=name)
        ax.set_xticks(range(len(labels)), labels, rotation=20)
    ax.set_xlabel(key)
    ax.set_ylabel("PA (%)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _bucket_plot(points: list[PointResult], buckets: list[str], path: Path) -> Path:
    import matplotlib.pyplot as plt

    groups = ["all", *buckets]
    width = 0.8 / len(groups)
    fig, ax = plt.subplots(figsize=(max(6, 0.9 * len(points) + 2), 4))
    for j, group in enumerate(groups):
        ax.bar([i + (j - (len(groups) - 1) / 2) * width for i in range(len(points))],
               [_cell(p.group(group), "PA") or 0.0 for p in points], width, label="all K" if group == "all" else group)
    ax.set_xticks(range(len(points)), [p.label for p in points], rotation=25, ha="right", fontsize=8)
    ax.set_ylabel("PA (%)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def write_plots(sweep_dir: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    keys, points = load_points(sweep_dir)
    buckets = bucket_names(points)
    plots = [_axis_plot(keys, points, k, buckets, sweep_dir / f"pa_vs_{k.replace('.', '_')}.png") for k in keys]
    plots.append(_bucket_plot(points, buckets, sweep_dir / "pa_by_bucket.png"))
    return plots


def build_report(sweep_dir: str | Path) -> tuple[Path, Path, list[Path]]:
    """Write ``results.md``, ``results.csv`` and the PNG plots into ``sweep_dir``."""
    sweep_dir = Path(sweep_dir)
    if not load_points(sweep_dir)[1]:
        raise SareError(f"{sweep_dir}: no finished points (no <point>/summary.json with resolved.yaml); run `sare run` first")
    md, out = write_tables(sweep_dir)
    write_refine_comparison(sweep_dir)
    return md, out, write_plots(sweep_dir)


def write_refine_comparison(sweep_dir: Path) -> Path | None:
    """With points that differ only in ``eval.refine``, ``refine_comparison.md`` (paper Table 4)."""
    from sare.eval.compare import markdown, refine_comparison
    from sare.train.checkpoint import atomic_write_text

    keys, points = load_points(sweep_dir)
    if keys != ["eval.refine"]:
        return None
    by_value = {bool(p.values["eval.refine"]): sweep_dir / p.label / "results.jsonl" for p in points}
    if set(by_value) != {False, True}:
        return None
    path = sweep_dir / "refine_comparison.md"
    text = "# SARe-Gen vs SARe-Refine (same checkpoint, same first-pass noise)\n\n" + markdown(refine_comparison(by_value[False], by_value[True]))
    atomic_write_text(path, text)
    return path


def console() -> Any:
    """A rich console; when output goes to a file or pipe, wide enough not to squeeze tables."""
    import sys

    from rich.console import Console

    return Console(width=None if sys.stdout.isatty() else 200)


def print_table(sweep_dir: str | Path) -> None:
    """A compact sweep table on the terminal (rich): overall metrics and PA per bucket;
    ``results.md`` has every column."""
    from rich.table import Table

    keys, points = load_points(sweep_dir)
    metrics, buckets = metric_names(points), bucket_names(points)
    t = Table(title=f"{Path(sweep_dir)}: {len(points)} points")
    for col in ["point", *keys, "n", *(DISPLAY[m][0] for m in metrics), *(f"PA {b}" for b in buckets), "PA left in place", "s/obj", "params"]:
        t.add_column(col, justify="left" if col == "point" else "right")
    for p in points:
        cells = [p.label, *(format_value(p.values[k]) for k in keys), p.summary["overall"].get("n")]
        cells += [_cell(p.group("all"), m) for m in metrics] + [_cell(p.group(b), "PA") for b in buckets]
        baseline = p.summary.get("baseline_PA")
        extra = [None if baseline is None else 100 * baseline, p.summary.get("time_per_object"), p.summary.get("parameters")]
        t.add_row(*(_text(v) for v in [*cells, *extra]))
    console().print(t)
