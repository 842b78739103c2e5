"""Registrar growth with the fragment count: CPU seconds per object and PA at K = 2, 5, 10, 15, 20.

    python benchmarks/bench_registrar.py [--pieces 2,5,10,15,20] [--objects 3] [--work bench_registrar_data]
        [--set key=value ...] [--json FILE]

For each K, ``sare data generate --pieces K-K`` writes ``--objects`` procedural objects (one
fracture each, both splits used: no model reads them; resumed when ``--work`` already holds
them), and the
``fracture_match`` registrar (recipe defaults, ``--set`` overrides a key, YAML values:
``--set assembly='{name: greedy, starts: 1}'``) assembles each one in this process with
ground-truth structure labels: the fracture samples and the contacts the heads would predict if
they were perfect. The model is left out, so these are the registrar's own time and its
upper-bound PA (the quickstart checkpoint takes K up to 20 itself: ``tests/test_part_slots.py``).

Time is this process's CPU time (``time.process_time``; the registrar is single-threaded numpy),
so a machine shared with other jobs slows the wall clock but not the figure. The table gives per
K the mean seconds per object, PA (GARF threshold) with a 95 % bootstrap interval over objects,
and the growth exponent p of time ∝ K^p fitted by least squares on log-log over all K and over
K ≥ 5.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
for path in (ROOT, ROOT / "plugins"):
    if str(path) not in sys.path:
        sys.path.insert(0, str(path))

from sare.data.dataset import FragmentDataset, PrepConfig, object_rng  # noqa: E402
from sare.eval.evaluator import score_sample  # noqa: E402
from sare.plugins import load_plugins  # noqa: E402
from sare.registrar_inputs import REGISTRATION_STREAM, densify, input_frame_surfaces, oracle_probability  # noqa: E402

#: samples per fragment, and extra samples on its fracture faces (as `benchmarks/registrar_calibration.py`)
POINTS, EXTRA, BAND = 3000, 2000, 0.03


def generate(root: Path, pieces: int, objects: int, seed: int) -> None:
    """Held-out objects broken into exactly ``pieces`` pieces (the CLI resumes a partial folder)."""
    cmd = [sys.executable, "-m", "sare.cli.main", "data", "generate", "--out", str(root), "--objects", str(objects),
           "--pieces", f"{pieces}-{pieces}", "--fractures", "1", "--seed", str(seed), "--quiet"]
    subprocess.run(cmd, check=True, cwd=ROOT, stdout=subprocess.DEVNULL)


def interval(values: list[float], rng: np.random.Generator, draws: int = 2000) -> tuple[float, float]:
    """95 % percentile bootstrap interval of the mean."""
    if len(values) < 2:
        return float("nan"), float("nan")
    means = rng.choice(np.asarray(values), size=(draws, len(values))).mean(1)
    return float(np.percentile(means, 2.5)), float(np.percentile(means, 97.5))


def exponent(ks: list[int], seconds: list[float]) -> float:
    """p of seconds ∝ K^p (least squares on log-log)."""
    if len(ks) < 2:
        return float("nan")
    return float(np.polyfit(np.log(ks), np.log(seconds), 1)[0])


def run_k(registry, root: Path, pieces: int, node: dict) -> list[dict]:
    registrar = registry.build("registrar", node, key="registrar")
    rows = []
    for split in ("train", "val"):  # no model reads these objects: both splits are held out from it
        rows.extend(_run_split(registry, registrar, root, split, pieces, len(rows)))
    return rows


def _run_split(registry, registrar, root: Path, split: str, pieces: int, offset: int) -> list[dict]:
    reader = registry.build("reader", {"name": "breaking_bad", "root": str(root), "split": split, "subset": "everyday",
                                       "min_parts": 2, "max_parts": pieces}, key="reader")
    alloc = registry.build("allocator", {"name": "area", "min_per_part": 16}, key="allocator")
    ds = FragmentDataset(reader, alloc, PrepConfig(queries=16 * pieces, max_parts=pieces), train=False, global_rotation=False, part_rotation=True)
    rows = []
    for index in range(len(ds)):
        s = ds.get(index)
        fs = reader.read(ds.items[index])
        rng = object_rng(0, REGISTRATION_STREAM, offset + index)
        surfaces = input_frame_surfaces(fs, s, POINTS, rng)
        surfaces, probs = densify(fs, s, surfaces, oracle_probability(s, surfaces, BAND), EXTRA, rng)
        start = time.process_time()
        reg = registrar.register(surfaces, probs, s.contact.astype(float), s.anchor, seed=offset + index)
        seconds = time.process_time() - start
        pa = float(score_sample(s, reg.rotations, reg.translations, "garf")[0]["PA"])
        rows.append({"K": pieces, "object": ds.items[index], "seconds": seconds, "PA": pa})
        print(f"K={pieces:2d} {ds.items[index]:40s} PA={pa:.3f} {seconds:7.2f} s", flush=True)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pieces", default="2,5,10,15,20", help="fragment counts K, comma-separated")
    ap.add_argument("--objects", type=int, default=3, help="objects per K")
    ap.add_argument("--work", default="bench_registrar_data", help="folder for the generated objects (kept, resumed)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--set", nargs="*", default=[], help="registrar parameters key=value (YAML values)")
    ap.add_argument("--json", default=None, help="also write the rows and the table here")
    args = ap.parse_args()
    registry = load_plugins().registry
    node = {"name": "fracture_match", **{k: yaml.safe_load(v) for k, v in (kv.split("=", 1) for kv in args.set)}}
    ks = [int(k) for k in args.pieces.split(",")]
    rows: list[dict] = []
    for k in ks:
        root = Path(args.work) / f"k{k}"
        generate(root, k, args.objects, args.seed + k)
        rows.extend(run_k(registry, root, k, node))
    rng = np.random.default_rng(0)
    table = []
    for k in ks:
        mine = [r for r in rows if r["K"] == k]
        lo, hi = interval([r["PA"] for r in mine], rng)
        table.append({"K": k, "objects": len(mine), "seconds_per_object": float(np.mean([r["seconds"] for r in mine])),
                      "PA": float(np.mean([r["PA"] for r in mine])), "PA_95": [lo, hi]})
    print("\n|  K | objects | CPU s / object | PA % [95 % CI] |\n|---:|---:|---:|---|")
    for t in table:
        print(f"| {t['K']:2d} | {t['objects']} | {t['seconds_per_object']:.2f} | {100 * t['PA']:.1f} [{100 * t['PA_95'][0]:.1f}, {100 * t['PA_95'][1]:.1f}] |")
    fits = {"all": exponent([t["K"] for t in table], [t["seconds_per_object"] for t in table]),
            "K>=5": exponent([t["K"] for t in table if t["K"] >= 5], [t["seconds_per_object"] for t in table if t["K"] >= 5])}
    print(f"\ngrowth: time ∝ K^p, p = {fits['all']:.2f} (all K), {fits['K>=5']:.2f} (K >= 5); registrar {json.dumps(node)}")
    if args.json:
        Path(args.json).write_text(json.dumps({"registrar": node, "rows": rows, "table": table, "exponent": fits}, indent=1))


if __name__ == "__main__":
    main()
