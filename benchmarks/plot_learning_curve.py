"""Plot a training run's loss terms (``metrics.csv``) and, when given, the held-out result.

    python benchmarks/plot_learning_curve.py TRAIN_DIR [--summary POINT_DIR/summary.json] --out docs/learning_curve.png
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("train_dir", type=Path)
    parser.add_argument("--summary", type=Path, default=None)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    rows = list(csv.DictReader((args.train_dir / "metrics.csv").open()))
    steps = [int(r["step"]) for r in rows]
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    for key in ("flow", "fracture", "contact"):
        if key in rows[0]:
            ax[0].plot(steps, [float(r[key]) for r in rows], label=key)
    ax[0].set_xlabel("step")
    ax[0].set_ylabel("loss")
    ax[0].set_yscale("log")
    ax[0].legend()
    ax[0].set_title(f"training losses ({args.train_dir.name})")
    ax[1].plot(steps, [float(r["lr"]) for r in rows], color="gray")
    ax[1].set_xlabel("step")
    ax[1].set_ylabel("learning rate")
    if args.summary:
        s = json.loads(args.summary.read_text())
        ax[1].set_title(f"held-out PA {100 * s['overall']['PA']:.1f} % (baseline {100 * s['baseline_PA']:.1f} %), n = {s['overall']['n']}")
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
