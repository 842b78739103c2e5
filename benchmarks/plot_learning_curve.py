"""Redraw a training directory's learning curve: smoothed loss terms from ``metrics.csv`` and,
when the run validated (``train.val_every``), validation PA from ``val_metrics.csv``.

``sare run`` already writes ``<train dir>/learning_curve.png`` (the ``csv`` logger); this draws
the same figure elsewhere, e.g. for docs/:

    python benchmarks/plot_learning_curve.py TRAIN_DIR --out docs/learning_curve.png
"""

from __future__ import annotations

import argparse
from pathlib import Path

from sare_loggers.csv_logger import FILES, read_rows
from sare_loggers.curve import plot_learning_curve


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("train_dir", type=Path)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    rows = {split: read_rows(args.train_dir / name) for split, name in FILES.items()}
    print(f"wrote {plot_learning_curve(rows['train'], rows['val'], args.out, args.train_dir.name)}")


if __name__ == "__main__":
    main()
