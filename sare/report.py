"""Sweep tables and plots from the point directories of a run (``sare report RUN_DIR``).

Each point directory holding ``summary.json`` and ``resolved.yaml`` is one row, so a partial
sweep simply has fewer rows. The swept keys come from ``sweep.json`` (written by
:func:`sare.sweep.run`), else from the recipe keys whose values differ between points.
Tables use the papers' display units, named in the column titles: PA in %, CD ×10⁻³,
rotation errors in degrees, translation errors ×10⁻².

Honest by construction: every PA carries a bootstrap 95 % interval over the point's objects (from
its ``results.jsonl``; points without one show the mean alone), and a fragment-count bucket that
holds the same objects as "all" at every point is shown once, as "all" (in tables and plots).
"""

from __future__ import annotations

import csv
import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from sare.errors import SareError
from sare.eval.intervals import bootstrap_ci
from sare.eval.metrics import METRICS, legend, object_groups
from sare.eval.tables import DISPLAY
from sare.sweep_points import format_value

#: ASCII unit suffixes of the CSV columns (same scaling as the Markdown table)
CSV_UNITS = {"PA": "pct", "CD": "x1e-3", "RMSE_R": "deg", "RMSE_T": "x1e-2", "RE": "deg", "TE": "x1e-2"}


@dataclass
class PointResult:
    label: str
    values: dict[str, Any]  # swept key -> value at this point
    summary: dict[str, Any]
    rows: list[dict[str, Any]] | None = field(default=None, repr=False)  # per object (results.jsonl), if kept

    def group(self, name: str) -> dict[str, Any] | None:
        return self.summary["overall"] if name == "all" else self.summary.get("buckets", {}).get(name)

    def members(self, name: str) -> list[dict[str, Any]] | None:
        """The per-object rows of group ``name`` (``all`` or ``K lo-hi``); None without rows."""
        if self.rows is None:
            return None
        bounds = _bucket_bounds(name)
        return [r for r in self.rows if bounds is None or bounds[0] <= int(r["K"]) <= bounds[1]]

    def interval(self, name: str, metric: str = "PA") -> tuple[float, float] | None:
        """Bootstrap 95 % interval of the group's mean ``metric`` (display units): from the objects'
        rows, else from the summary's ``<metric>_lo`` / ``_hi``; None when neither is there."""
        members = self.members(name)
        if not members:
            group = self.group(name) or {}
            low, high = group.get(f"{metric}_lo"), group.get(f"{metric}_hi")
            if low is None or high is None or math.isnan(float(low)):
                return None
            return float(low) * DISPLAY[metric][1], float(high) * DISPLAY[metric][1]
        members = [r for r in members if r.get(metric) is not None]
        low, high = bootstrap_ci([float(r[metric]) for r in members], groups=object_groups(members))
        scale = DISPLAY[metric][1]
        return None if math.isnan(low) else (low * scale, high * scale)


def _bucket_bounds(name: str) -> tuple[int, int] | None:
    found = re.fullmatch(r"K (\d+)-(\d+)", name)
    return (int(found.group(1)), int(found.group(2))) if found else None


def _read_rows(path: Path) -> list[dict[str, Any]] | None:
    if not path.is_file():
        return None
    return _parsed(path, lambda text: [json.loads(line) for line in text.splitlines() if line.strip()])


def _parsed(path: Path, parse: Any) -> Any:
    """``parse(text of path)``; a corrupt file is one line naming it, not a traceback."""
    try:
        return parse(path.read_text())
    except (ValueError, yaml.YAMLError) as exc:  # json.JSONDecodeError is a ValueError
        raise SareError(f"{path} is corrupt ({(str(exc).splitlines() or [''])[0]}); restore it, or delete its point folder and rerun") from None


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
    meta = _parsed(meta_path, json.loads) if meta_path.is_file() else {}
    order = [p["label"] for p in meta.get("points", [])]
    found = {d.name: d for d in sweep_dir.iterdir() if (d / "summary.json").is_file() and (d / "resolved.yaml").is_file()}
    labels = [lab for lab in order if lab in found] + sorted(set(found) - set(order))
    recipes = {lab: _parsed(found[lab] / "resolved.yaml", yaml.safe_load)["recipe"] for lab in labels}
    if "axes" in meta:
        keys = list(meta["axes"])
    else:
        flat = [_leaves(r) for r in recipes.values()]
        keys = [k for k in (flat[0] if flat else {}) if any(json.dumps(f.get(k), sort_keys=True) != json.dumps(flat[0][k], sort_keys=True) for f in flat)]
    # a point's value on an axis is what it set (a section axis sets a few keys of its section)
    overrides = {p["label"]: p.get("overrides", {}) for p in meta.get("points", [])}
    points = [
        PointResult(lab, {k: overrides.get(lab, {}).get(k, _select(recipes[lab], k)) for k in keys}, _parsed(found[lab] / "summary.json", json.loads),
                    _read_rows(found[lab] / "results.jsonl"))
        for lab in labels
    ]
    return keys, points


def bucket_names(points: list[PointResult], distinct: bool = True) -> list[str]:
    """Fragment-count buckets present in any summary (``K lo-hi``), in first-seen order; with
    ``distinct``, without those that repeat "all" (:func:`same_as_all`)."""
    names: list[str] = []
    for p in points:
        names += [b for b in p.summary.get("buckets", {}) if b.startswith("K ") and b not in names]
    return [b for b in names if not (distinct and same_as_all(points, b))]


def same_as_all(points: list[PointResult], bucket: str) -> bool:
    """True when ``bucket`` holds the same objects as "all" at every point: by the objects' names
    when results.jsonl is there, else by equal counts and equal values of every metric."""
    for p in points:
        members, everyone = p.members(bucket), p.members("all")
        if members is not None and everyone is not None:
            if [r.get("name") for r in members] != [r.get("name") for r in everyone]:
                return False
            continue
        group, overall = p.group(bucket), p.group("all")
        if group is None or any(group.get(k) != overall.get(k) for k in {"n", *METRICS.get(p.summary.get("protocol", "garf"), ())}):
            return False
    return True


def metric_names(points: list[PointResult]) -> list[str]:
    names: list[str] = []
    for p in points:
        names += [m for m in METRICS.get(p.summary.get("protocol", "garf"), ()) if m not in names]
    return names


def _cell(group: dict[str, Any] | None, metric: str) -> float | None:
    if group is None or metric not in group or group[metric] is None or math.isnan(float(group[metric])):
        return None
    return float(group[metric]) * DISPLAY[metric][1]


@dataclass(frozen=True)
class Estimate:
    """A mean over objects with its bootstrap 95 % interval (None where per-object rows are missing)."""

    mean: float
    interval: tuple[float, float] | None = None


def _estimate(p: PointResult, group: str, metric: str) -> Estimate | None:
    mean = _cell(p.group(group), metric)
    return None if mean is None else Estimate(mean, p.interval(group, metric) if p.group(group) else None)


def paired_delta(point: PointResult, baseline: PointResult, metric: str = "PA") -> Estimate | None:
    """``metric`` of ``point`` minus ``baseline``'s over the fractures both evaluated (by name), in
    display units, with a bootstrap 95 % interval of the mean paired difference (resampling the
    same fractures for both); None without per-object rows or shared fractures."""
    if point.rows is None or baseline.rows is None:
        return None
    theirs = {r["name"]: r.get(metric) for r in baseline.rows}
    diffs = [float(r[metric]) - float(theirs[r["name"]]) for r in point.rows
             if r.get(metric) is not None and theirs.get(r["name"]) is not None]
    if not diffs:
        return None
    scale = DISPLAY[metric][1]
    low, high = bootstrap_ci(diffs)
    return Estimate(float(np.mean(diffs)) * scale, None if math.isnan(low) else (low * scale, high * scale))


def baseline_point(points: list[PointResult], label: str | None) -> PointResult | None:
    """The point named ``label`` (``--baseline``); an unknown label is one line listing the points."""
    if label is None:
        return None
    for p in points:
        if p.label == label:
            return p
    raise SareError(f"--baseline: no finished point '{label}' (points: {', '.join(p.label for p in points) or 'none'})")


def delta_title(baseline: str) -> str:
    return f"ΔPA vs {baseline} (pp) [95% CI, paired]"


def table(sweep_dir: str | Path, baseline: str | None = None) -> tuple[list[str], list[str], list[list[Any]]]:
    """(Markdown column titles, CSV column names, rows of values in display units; None = empty).

    PA cells are :class:`Estimate` objects; each takes three CSV columns (mean, ``_lo``, ``_hi``).
    With ``baseline`` (a point label), a column of :func:`paired_delta` against that point follows
    the overall PA."""
    keys, points = load_points(sweep_dir)
    base = baseline_point(points, baseline)
    metrics, buckets = metric_names(points), bucket_names(points)
    md_cols, csv_cols = ["point", *keys, "n"], ["point", *keys, "n"]
    for group in ["all", *buckets]:
        suffix = "" if group == "all" else f" [{group}]"
        at = "" if group == "all" else f"@{group.replace(' ', '')}"
        md_cols += [DISPLAY[m][0] + (" [95% CI]" if m == "PA" else "") + suffix for m in metrics]
        for m in metrics:
            name = f"{m}_{CSV_UNITS[m]}"
            csv_cols += [name + at, *((f"{name}_lo{at}", f"{name}_hi{at}") if m == "PA" else ())]
        if group == "all" and base is not None:
            md_cols.append(delta_title(base.label))
            csv_cols += ["dPA_pp", "dPA_pp_lo", "dPA_pp_hi"]
    md_cols += ["PA if left in place (%)", "time/obj (s)", "parameters"]
    csv_cols += ["baseline_PA_pct", "time_per_object_s", "parameters"]
    rows = []
    for p in points:
        row: list[Any] = [p.label, *(format_value(p.values[k]) for k in keys), p.summary["overall"].get("n")]
        for group in ["all", *buckets]:
            row += [_estimate(p, group, m) if m == "PA" else _cell(p.group(group), m) for m in metrics]
            if group == "all" and base is not None:
                row.append(Delta(paired_delta(p, base)))
        left = p.summary.get("baseline_PA")
        row += [None if left is None else 100 * left, p.summary.get("time_per_object"), p.summary.get("parameters")]
        rows.append(row)
    return md_cols, csv_cols, rows


@dataclass(frozen=True)
class Delta:
    """A paired difference cell: signed, with its interval; three CSV columns."""

    estimate: Estimate | None


def _text(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, Delta):
        e = value.estimate
        if e is None:
            return "-"
        return f"{e.mean:+.2f}" + ("" if e.interval is None else f" [{e.interval[0]:+.1f}, {e.interval[1]:+.1f}]")
    if isinstance(value, Estimate):
        return _text(value.mean) + ("" if value.interval is None else f" [{value.interval[0]:.1f}, {value.interval[1]:.1f}]")
    if isinstance(value, float):
        return f"{value:.3f}" if abs(value) < 1 else f"{value:.2f}"
    return str(value)


def _csv_cells(row: list[Any]) -> list[Any]:
    out: list[Any] = []
    for v in row:
        if isinstance(v, Delta):
            e = v.estimate
            out += ["", "", ""] if e is None else [e.mean, *(e.interval if e.interval else ("", ""))]
        elif isinstance(v, Estimate):
            out += [v.mean, *(v.interval if v.interval else ("", ""))]
        else:
            out.append("" if v is None else v)
    return out


def write_tables(sweep_dir: Path, baseline: str | None = None) -> tuple[Path, Path]:
    from sare.atomic import atomic_write_text

    md_cols, csv_cols, rows = table(sweep_dir, baseline)
    points = load_points(sweep_dir)[1]
    protocols = sorted({p.summary.get("protocol", "?") for p in points})
    merged = [b for b in bucket_names(points, distinct=False) if same_as_all(points, b)]
    notes = [f"Protocol: {', '.join(protocols) or '-'}; {len(rows)} points."]
    if any(isinstance(v, Estimate) and v.interval for r in rows for v in r):
        notes.append("PA: mean over objects [bootstrap 95 % interval over objects, 2000 resamples].")
    if merged:
        notes.append(f"Every object falls in {', '.join(merged)}: shown once, as 'all'.")
    if baseline is not None:
        notes.append(f"ΔPA: each point's PA minus {baseline}'s on the fractures both evaluated, in percentage points "
                     "[bootstrap 95 % interval of the mean paired difference, the same fractures resampled for both].")
    lines = [f"# {sweep_dir.name}", "", " ".join(notes), "",
             "| " + " | ".join(md_cols) + " |", "|" + "|".join("---" if i == 0 else "---:" for i in range(len(md_cols))) + "|"]
    lines += ["| " + " | ".join(_text(v) for v in r) + " |" for r in rows]
    lines += [""] + [legend(protocol) for protocol in protocols if protocol in METRICS]
    md = sweep_dir / "results.md"
    atomic_write_text(md, "\n".join(lines) + "\n")
    out = sweep_dir / "results.csv"
    with out.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(csv_cols)
        writer.writerows([_csv_cells(r) for r in rows])
    return md, out


# -- plots -----------------------------------------------------------------------------------
def _numeric(values: list[Any]) -> bool:
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)


def _errors(estimates: list[Estimate]) -> np.ndarray | None:
    """(2, n) error-bar lengths below and above each mean; None when no estimate has an interval."""
    if not any(e.interval for e in estimates):
        return None
    return np.array([[e.mean - e.interval[0], e.interval[1] - e.mean] if e.interval else [0.0, 0.0] for e in estimates]).T


def axis_series(keys: list[str], points: list[PointResult], key: str, buckets: list[str]) -> tuple[list[Any], dict[str, dict[str, Estimate]]]:
    """The x values of swept ``key`` and the PA series against it: one per combination of the
    other keys (PA over all objects), or, for a one-key sweep, "all" plus each distinct bucket."""
    xs: list[Any] = []
    for p in points:
        if json.dumps(p.values[key], sort_keys=True) not in [json.dumps(x, sort_keys=True) for x in xs]:
            xs.append(p.values[key])
    others = [k for k in keys if k != key]
    series: dict[str, dict[str, Estimate]] = {}  # series -> x label -> PA
    for p in points:
        x = format_value(p.values[key])
        groups = [("all", ", ".join(f"{k.split('.')[-1]}={format_value(p.values[k])}" for k in others))] if others else \
            [(g, "PA all" if g == "all" else f"PA {g}") for g in ["all", *buckets]]
        for group, name in groups:
            est = _estimate(p, group, "PA")
            if est is not None:
                series.setdefault(name, {})[x] = est
    return xs, series


def _axis_plot(keys: list[str], points: list[PointResult], key: str, buckets: list[str], path: Path) -> Path:
    """:func:`axis_series` drawn with 95 % intervals as error bars."""
    import matplotlib.pyplot as plt

    xs, series = axis_series(keys, points, key, buckets)
    labels = [format_value(x) for x in xs]
    fig, ax = plt.subplots(figsize=(6, 4))
    numeric = _numeric(xs)
    width = 0.8 / max(1, len(series))
    for j, (name, ys) in enumerate(series.items()):
        at = [(x, i, ys[lab]) for i, (x, lab) in enumerate(zip(xs, labels, strict=True)) if lab in ys]
        est = [e for _, _, e in at]
        if numeric:
            ax.errorbar([x for x, _, _ in at], [e.mean for e in est], yerr=_errors(est), marker="o", capsize=3, label=name)
        else:
            ax.bar([i + (j - (len(series) - 1) / 2) * width for _, i, _ in at], [e.mean for e in est], width,
                   yerr=_errors(est), capsize=3, label=name)
    if numeric:
        ax.set_xticks(xs)
    else:
        ax.set_xticks(range(len(labels)), labels, rotation=20)
    ax.set_xlabel(key)
    ax.set_ylabel("PA (%), 95 % CI over objects" if any(e.interval for ys in series.values() for e in ys.values()) else "PA (%)")
    if len(series) > 1:
        ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _bucket_plot(points: list[PointResult], buckets: list[str], path: Path) -> Path:
    """PA per point for "all" and each distinct bucket, with 95 % intervals."""
    import matplotlib.pyplot as plt

    groups = ["all", *buckets]
    width = 0.8 / len(groups)
    fig, ax = plt.subplots(figsize=(max(6, 0.9 * len(points) + 2), 4))
    for j, group in enumerate(groups):
        at = [(i, e) for i, p in enumerate(points) if (e := _estimate(p, group, "PA")) is not None]
        ax.bar([i + (j - (len(groups) - 1) / 2) * width for i, _ in at], [e.mean for _, e in at], width,
               yerr=_errors([e for _, e in at]), capsize=3, label="all K" if group == "all" else group)
    ax.set_xticks(range(len(points)), [p.label for p in points], rotation=25, ha="right", fontsize=8)
    ax.set_ylabel("PA (%), 95 % CI over objects" if any(p.rows for p in points) else "PA (%)")
    if len(groups) > 1:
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


def build_report(sweep_dir: str | Path, baseline: str | None = None) -> tuple[Path, Path, list[Path]]:
    """Write ``results.md``, ``results.csv`` and the PNG plots into ``sweep_dir``; ``baseline``
    (a point label) adds the paired ΔPA column (:func:`paired_delta`)."""
    sweep_dir = Path(sweep_dir)
    if not load_points(sweep_dir)[1]:
        raise SareError(f"{sweep_dir}: no finished points (no <point>/summary.json with resolved.yaml); run `sare run` first")
    md, out = write_tables(sweep_dir, baseline)
    write_refine_comparison(sweep_dir)
    return md, out, write_plots(sweep_dir)


def write_refine_comparison(sweep_dir: Path) -> Path | None:
    """With points that differ only in ``eval.refine``, ``refine_comparison.md`` (paper Table 4)."""
    from sare.atomic import atomic_write_text
    from sare.eval.compare import markdown, refine_comparison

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


def print_table(sweep_dir: str | Path, baseline: str | None = None) -> None:
    """A compact sweep table on the terminal (rich): overall metrics and PA per bucket (and ΔPA
    against ``baseline``); ``results.md`` has every column."""
    from rich.table import Table

    keys, points = load_points(sweep_dir)
    base = baseline_point(points, baseline)
    metrics, buckets = metric_names(points), bucket_names(points)
    t = Table(title=f"{Path(sweep_dir)}: {len(points)} points")
    delta = [f"ΔPA vs {base.label}"] if base is not None else []
    for col in ["point", *keys, "n", *(DISPLAY[m][0] for m in metrics), *delta, *(f"PA {b}" for b in buckets), "PA left in place", "s/obj", "params"]:
        t.add_column(col, justify="left" if col == "point" else "right")
    for p in points:
        cells = [p.label, *(format_value(p.values[k]) for k in keys), p.summary["overall"].get("n")]
        cells += [_estimate(p, "all", m) if m == "PA" else _cell(p.group("all"), m) for m in metrics]
        cells += [Delta(paired_delta(p, base))] if base is not None else []
        cells += [_estimate(p, b, "PA") for b in buckets]
        baseline = p.summary.get("baseline_PA")
        extra = [None if baseline is None else 100 * baseline, p.summary.get("time_per_object"), p.summary.get("parameters")]
        t.add_row(*(_text(v) for v in [*cells, *extra]))
    console().print(t)
