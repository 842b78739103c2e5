"""Is the registrar's per-fragment confidence calibrated, or only a ranking score?

    python benchmarks/confidence_calibration.py --results runs/quickstart/default/results.jsonl [FILE ...] --out DIR

Reads evaluator results (``results.jsonl``, one fracture a line; several files are pooled) and
scores every free fragment (the anchor, fixed at confidence 1, is left out; a fragment the
registrar did not place scores 0, as the evaluator's ``confidence_auroc`` does). Prints and
writes to ``DIR``: ``table.md`` (AUROC over all free fragments and over the placed ones, the
reliability table in 10 equal-width bins with each bin's share right, its Wilson 95 % interval
and count, the ECE, the date and the commit), ``calibration.json`` (the same numbers) and
``reliability.png`` (share right against mean confidence, with the diagonal a calibrated score
would follow).
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np

from sare.atomic import atomic_write_text, write_atomically
from sare.errors import SareError
from sare.eval.calibration import (
    Bin,
    FreeFragments,
    expected_calibration_error,
    free_fragments,
    reliability_bins,
    wilson_interval,
)
from sare.eval.metrics import auroc
from sare.paths import check_out_dir

ROOT = Path(__file__).resolve().parents[1]
REQUIRED = ("name", "anchor", "part_correct", "registration")
#: what a confidence of at least t means: the share right among the fragments scored t or more
THRESHOLDS = (0.1, 0.2, 0.3, 0.4, 0.5)


def read_rows(paths: list[Path]) -> list[dict[str, Any]]:
    """Every result row of ``paths``; a missing file, a line that is not JSON or a row without
    the keys the table needs is a one-line error naming the file and line."""
    rows = []
    for path in paths:
        if not path.is_file():
            raise SareError(f"--results {path}: no such file; give an evaluation's results.jsonl")
        for number, line in enumerate(path.read_text().splitlines(), 1):
            if not line.strip():
                continue
            try:
                row = json.loads(line)
            except json.JSONDecodeError as exc:
                raise SareError(f"{path}:{number}: not JSON ({exc.msg}); give an evaluation's results.jsonl") from None
            missing = [k for k in REQUIRED if not isinstance(row, dict) or k not in row]
            if missing:
                raise SareError(f"{path}:{number}: no '{missing[0]}' in the row; evaluate with a registrar (eval.registrar set) to record confidences")
            rows.append(row)
    if not rows:
        raise SareError(f"--results {' '.join(map(str, paths))}: no result rows")
    return rows


def commit() -> dict[str, Any]:
    """The commit (short hash, date) of the checkout that ran this, and whether it had uncommitted changes."""
    def git(*args: str) -> str:
        return subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True, text=True, check=False).stdout.strip()

    head, _, date = git("log", "-1", "--format=%h %ad", "--date=short").partition(" ")
    return {"hash": head or "unknown", "date": date, "dirty": bool(git("status", "--porcelain", "--untracked-files=no"))}


def summarise(free: FreeFragments, fractures: int) -> dict[str, Any]:
    y, placed = free.correct, free.placed
    bins = reliability_bins(free.confidence, y)

    def area(scores: np.ndarray, labels: np.ndarray) -> float | None:
        value = auroc(scores, labels.astype(float))
        return None if math.isnan(value) else value

    return {"fractures": fractures, "fragments": int(len(y)), "correct": int(y.sum()), "placed": int(placed.sum()),
            "correct_placed": int(y[placed].sum()), "auroc": area(free.confidence, y),
            "auroc_placed": area(free.confidence[placed], y[placed]), "ece": expected_calibration_error(bins),
            "bins": [vars(b) for b in bins], "at_least": [at_least(free, t) for t in THRESHOLDS]}


def at_least(free: FreeFragments, threshold: float) -> dict[str, Any]:
    """The fragments with confidence >= ``threshold``: how many, how many right, the Wilson interval."""
    inside = free.confidence >= threshold
    n, k = int(inside.sum()), int(free.correct[inside].sum())
    lo, hi = wilson_interval(k, n)
    return {"threshold": threshold, "n": n, "correct": k, "share": k / n if n else math.nan, "share_lo": lo, "share_hi": hi}


def finite(value: Any) -> Any:
    """``value`` with nan (an empty bin's statistics) as None, which JSON can hold."""
    if isinstance(value, float) and math.isnan(value):
        return None
    if isinstance(value, dict):
        return {k: finite(v) for k, v in value.items()}
    if isinstance(value, list):
        return [finite(v) for v in value]
    return value


def cell(value: float, digits: int = 3) -> str:
    return "–" if value is None or math.isnan(value) else f"{value:.{digits}f}"


def markdown(summary: dict[str, Any], sources: list[str], measured: str, code: dict[str, Any]) -> str:
    s = summary
    at = f"`{code['hash']}` ({code['date']}" + (", with uncommitted changes)" if code["dirty"] else ")")
    lines = [f"Measured {measured} with the code at commit {at}, from {', '.join(f'`{p}`' for p in sources)}.", "",
             f"{s['fractures']} fractures, {s['fragments']} free fragments (the anchor left out), {s['correct']} placed right; "
             f"the registrar placed {s['placed']} ({s['correct_placed']} right), the flow's pose stands for the other "
             f"{s['fragments'] - s['placed']} (scored at confidence 0).", "",
             f"- confidence AUROC, all free fragments: **{cell(s['auroc'])}**",
             f"- confidence AUROC, placed fragments only: {cell(s['auroc_placed'])}",
             f"- expected calibration error (10 bins): {cell(s['ece'])}", "",
             "| confidence | n | mean confidence | right | share right | Wilson 95 % |", "|---|---:|---:|---:|---:|---|"]
    for b in map(lambda d: Bin(**d), s["bins"]):
        close = "]" if b.hi == 1.0 else ")"
        interval = f"[{cell(b.share_lo, 2)}, {cell(b.share_hi, 2)}]" if b.n else "–"
        lines.append(f"| [{b.lo:.1f}, {b.hi:.1f}{close} | {b.n} | {cell(b.mean_confidence)} | {b.correct} | {cell(b.share, 2)} | {interval} |")
    lines += ["", "| confidence at least | n | right | share right | Wilson 95 % |", "|---:|---:|---:|---:|---|"]
    for t in s["at_least"]:
        interval = f"[{cell(t['share_lo'], 2)}, {cell(t['share_hi'], 2)}]" if t["n"] else "–"
        lines.append(f"| {t['threshold']:.1f} | {t['n']} | {t['correct']} | {cell(t['share'], 2)} | {interval} |")
    return "\n".join(lines) + "\n"


def diagram(summary: dict[str, Any], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    bins = [Bin(**d) for d in summary["bins"]]
    full = [b for b in bins if b.n]
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(5.5, 6.5), sharex=True, gridspec_kw={"height_ratios": [3, 1]})
    top.plot([0, 1], [0, 1], color="0.6", linestyle="--", label="calibrated")
    x = np.array([b.mean_confidence for b in full])
    share = np.array([b.share for b in full])
    # clipped at 0: at a share of exactly 0 or 1 the bound can round a hair past it
    err = np.clip(np.array([[b.share - b.share_lo for b in full], [b.share_hi - b.share for b in full]]), 0.0, None)
    top.errorbar(x, share, yerr=err, fmt="o", capsize=3, label="share right (Wilson 95 %)")
    for b in full:
        top.annotate(f"n={b.n}", (b.mean_confidence, b.share), textcoords="offset points", xytext=(5, -12), fontsize=7)
    top.set(ylabel="share of fragments placed right", xlim=(0, 1), ylim=(-0.02, 1.02), title=title)
    top.legend(loc="lower right", fontsize=8)
    bottom.bar([b.lo for b in bins], [b.n for b in bins], width=0.1, align="edge", color="0.5", edgecolor="white")
    bottom.set(xlabel="registrar confidence", ylabel="fragments")
    fig.tight_layout()
    write_atomically(path, lambda tmp: fig.savefig(tmp, format="png", dpi=130))
    plt.close(fig)


def run(paths: list[Path], out: Path) -> dict[str, Any]:
    out = check_out_dir(out, "--out")
    rows = read_rows(paths)
    summary = summarise(free_fragments(rows), len(rows))
    measured, code = datetime.date.today().isoformat(), commit()
    text = markdown(summary, [str(p) for p in paths], measured, code)
    atomic_write_text(out / "table.md", text)
    record = {"measured": measured, "commit": code, "results": [str(p) for p in paths], **summary}
    atomic_write_text(out / "calibration.json", json.dumps(finite(record), indent=1, allow_nan=False) + "\n")
    diagram(summary, out / "reliability.png", f"registrar confidence, {summary['fragments']} free fragments of {len(rows)} fractures")
    print(text, end="")
    print(f"wrote {out}/: table.md, calibration.json, reliability.png")
    return summary


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--results", type=Path, nargs="+", required=True, help="evaluator results.jsonl files (pooled)")
    ap.add_argument("--out", type=Path, required=True, help="folder for table.md, calibration.json and reliability.png")
    args = ap.parse_args(argv)
    try:
        run(args.results, args.out)
    except SareError as exc:
        print(f"confidence_calibration.py: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
