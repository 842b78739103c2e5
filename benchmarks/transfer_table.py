"""The transfer table of issue 13 from the evaluations that ``sare run recipes/transfer.yaml`` wrote.

    python benchmarks/transfer_table.py runs/transfer [more sweep dirs] [--json docs/results/transfer/transfer.json]
        [--common runs/transfer_qs ...]

Every point directory under the given sweep directories (``sare run`` writes ``resolved.yaml`` in
each) is read by its resolved recipe: ``data.generate.fracturer.name`` and
``data.generate.shapes.families`` name the variant; a point with ``eval.root`` set was evaluated on
the real-object set, its twin with ``eval.root: null`` on the variant's own generated held-out
objects. So one sweep of the whole recipe and one sweep per variant read alike. Printed as Markdown: PA with a bootstrap 95 %
interval over fractures for each variant on both sets, PA per fragment count K and per object on
the real set, and each variant's paired difference from the first on the real set (the same
fractures, so the interval of the mean per-fracture difference). A variant without an
evaluation is printed as "not run". ``--common`` names sweeps that evaluated the variants on one
shared generated held-out set (``eval.root`` the quickstart's data): each variant's PA there and
its paired difference from the first variant, the issue's "no more than 2 points lost" check.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import OmegaConf

from sare.eval.intervals import bootstrap_ci

#: (table label, data.generate.fracturer name, data.generate.shapes families), in the issue's order
VARIANTS = (
    ("8 classic families, smooth fractures (voronoi)", "voronoi", "classic"),
    ("8 classic families, rough fractures", "rough", "classic"),
    ("18 families + stretch 0.3 + random up axes, smooth", "voronoi", "all"),
    ("18 families + stretch 0.3 + random up axes, rough", "rough", "all"),
)


def _rows(directory: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in (directory / "results.jsonl").read_text().splitlines() if line.strip()]


def _points(sweep_dirs: list[Path], common: bool = False) -> dict[tuple[str, str, str], Path]:
    """(fracturer, families, set) -> the directory of the point's finished evaluation; the set is
    ``common`` for the ``--common`` sweeps, else ``real`` (``eval.root`` set) or ``generated``."""
    out = {}
    for resolved in sorted(p for d in sweep_dirs for p in d.glob("*/resolved.yaml") if (p.parent / "eval_done.json").is_file()):
        recipe = OmegaConf.load(resolved).recipe
        gen = recipe.data.generate
        where = "common" if common else "real" if recipe.eval.root is not None else "generated"
        out[(str(gen.fracturer.name), str(gen.shapes.families), where)] = resolved.parent
    return out


def _paired(first: dict[str, float] | None, mine: dict[str, float] | None) -> dict[str, float] | None:
    """Mean per-fracture difference ``mine - first`` with its bootstrap interval (same fractures only)."""
    if first is None or mine is None or mine.keys() != first.keys():
        return None
    diff = np.array([mine[n] - first[n] for n in first])
    lo, hi = bootstrap_ci(diff)
    return {"mean": float(diff.mean()), "lo": lo, "hi": hi, "n": int(diff.size)}


def _pa(values: np.ndarray) -> dict[str, float]:
    lo, hi = bootstrap_ci(values)
    return {"PA": float(values.mean()), "PA_lo": lo, "PA_hi": hi, "n": int(values.size)}


def _cell(stat: dict[str, float] | None) -> str:
    if stat is None:
        return "not run"
    return f"{100 * stat['PA']:.1f} [{100 * stat['PA_lo']:.1f}, {100 * stat['PA_hi']:.1f}]"


def _object(name: str) -> str:
    """``everyday/Bunny/bunny/fractured_0`` -> ``Bunny/bunny``."""
    parts = name.split("/")
    return "/".join(parts[-3:-1]) if len(parts) >= 3 else name


def build(sweep_dirs: list[Path], common_dirs: list[Path] = ()) -> dict[str, Any]:
    points = _points(sweep_dirs) | _points(list(common_dirs), common=True)
    variants = []
    for label, fracturer, families in VARIANTS:
        real, gen, common = (_rows(points[key]) if (key := (fracturer, families, where)) in points else None
                             for where in ("real", "generated", "common"))
        entry: dict[str, Any] = {"label": label, "fracturer": fracturer, "families": families}
        if real is not None:
            pa = np.array([r["PA"] for r in real])
            ks = np.array([r["K"] for r in real])
            entry["real"] = _pa(pa)
            entry["real_baseline_PA"] = float(np.mean([r["baseline_PA"] for r in real]))
            entry["real_per_K"] = {int(k): _pa(pa[ks == k]) for k in sorted(set(ks.tolist()))}
            objects = sorted({_object(r["name"]) for r in real})
            entry["real_per_object"] = {o: _pa(np.array([r["PA"] for r in real if _object(r["name"]) == o])) for o in objects}
            entry["real_per_fracture"] = {r["name"]: float(r["PA"]) for r in real}
        if gen is not None:
            entry["generated"] = _pa(np.array([r["PA"] for r in gen]))
            entry["generated_baseline_PA"] = float(np.mean([r["baseline_PA"] for r in gen]))
        if common is not None:
            entry["common"] = _pa(np.array([r["PA"] for r in common]))
            entry["common_per_fracture"] = {r["name"]: float(r["PA"]) for r in common}
        variants.append(entry)
    for v in variants[1:]:
        for where in ("real", "common"):
            if (d := _paired(variants[0].get(f"{where}_per_fracture"), v.get(f"{where}_per_fracture"))) is not None:
                v[f"{where}_minus_first"] = d
    return {"sweeps": [str(d) for d in sweep_dirs], "common_sweeps": [str(d) for d in common_dirs], "variants": variants}


def _diff(v: dict[str, Any], key: str, first: bool) -> str:
    d = v.get(key)
    return "–" if first else "not run" if d is None else f"{100 * d['mean']:+.1f} [{100 * d['lo']:+.1f}, {100 * d['hi']:+.1f}]"


def markdown(doc: dict[str, Any]) -> str:
    vs = doc["variants"]
    lines = ["| training data | PA real objects (%) [95 % CI] | PA generated held-out (%) [95 % CI] | real − first row (points) [95 % CI] |",
             "|---|---:|---:|---:|"]
    for v in vs:
        lines.append(f"| {v['label']} | {_cell(v.get('real'))} | {_cell(v.get('generated'))} | {_diff(v, 'real_minus_first', v is vs[0])} |")
    if any("common" in v for v in vs):
        n = next(v["common"]["n"] for v in vs if "common" in v)
        lines += ["", f"On one shared generated held-out set ({n} fractures, the quickstart's), paired:", "",
                  "| training data | PA (%) [95 % CI] | − first row (points) [95 % CI] |", "|---|---:|---:|"]
        lines += [f"| {v['label']} | {_cell(v.get('common'))} | {_diff(v, 'common_minus_first', v is vs[0])} |" for v in vs]
    run = [v for v in vs if "real" in v]
    if run:
        first = run[0]
        lines.append("")
        generated = f", {first['generated']['n']} generated held-out fractures per variant" if "generated" in first else ""
        lines.append(f"n = {first['real']['n']} real-object fractures{generated}; leaving every fragment in place scores "
                     f"{100 * first['real_baseline_PA']:.1f} % on the real set (the anchor only).")
        ks = sorted(first["real_per_K"])
        lines += ["", "PA (%) on the real-object set per fragment count K [95 % CI]:", "",
                  "| training data | " + " | ".join(f"K = {k} (n = {first['real_per_K'][k]['n']})" for k in ks) + " |",
                  "|---|" + "---:|" * len(ks)]
        for v in run:
            lines.append(f"| {v['label']} | " + " | ".join(_cell(v["real_per_K"].get(k)) for k in ks) + " |")
        objects = list(first["real_per_object"])
        lines += ["", "PA (%) on the real-object set per object (3 fractures each):", "",
                  "| training data | " + " | ".join(objects) + " |", "|---|" + "---:|" * len(objects)]
        for v in run:
            lines.append(f"| {v['label']} | " + " | ".join(f"{100 * v['real_per_object'][o]['PA']:.1f}" for o in objects) + " |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sweep_dirs", type=Path, nargs="+", help="sweep directories of recipes/transfer.yaml (runs/transfer)")
    parser.add_argument("--json", type=Path, default=None, help="also write the numbers as JSON here")
    parser.add_argument("--common", type=Path, nargs="*", default=[], help="sweeps that evaluated the variants on one shared generated held-out set")
    args = parser.parse_args()
    doc = build(args.sweep_dirs, args.common)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(doc, indent=1) + "\n")
    print(markdown(doc), end="")


if __name__ == "__main__":
    main()
