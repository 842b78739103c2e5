"""Held-out PA along training: train a recipe's checkpoint while keeping a snapshot at every
``train.checkpoint_every`` steps, evaluate each snapshot on the eval split, plot PA (with its
bootstrap 95 % interval over objects) and CD against the step. The snapshots of one run share its
learning-rate schedule, so an early snapshot is a point on this run, not a shorter training.

    python benchmarks/learning_curve.py recipes/sare_gen_cpu.yaml --out docs/results/sare_gen_cpu/curve.png [--keep DIR] [overrides...]
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from sare import stages  # noqa: E402
from sare.config import load_recipe  # noqa: E402
from sare.plugins import load_plugins  # noqa: E402
from sare.train.trainer import Trainer  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("recipe")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--keep", type=Path, default=None, help="keep the snapshots and their evaluations here")
    parser.add_argument("overrides", nargs="*")
    args = parser.parse_intermixed_args()
    recipe = load_recipe(args.recipe, args.overrides)
    stages.data_stage(recipe, load_plugins().registry)
    work = args.keep or Path(tempfile.mkdtemp(prefix="sare_curve_"))
    work.mkdir(parents=True, exist_ok=True)
    snapshots: list[tuple[int, Path]] = []
    save = Trainer.save

    def save_and_keep(self: Trainer, step: int) -> None:
        save(self, step)
        snapshots.append((step, work / f"step_{step}.safetensors"))
        shutil.copy2(self.checkpoint_dir / "model.safetensors", snapshots[-1][1])

    Trainer.save = save_and_keep  # type: ignore[method-assign]
    stages.train_stage(recipe, work / "train", load_plugins(), progress=False)
    rows = []
    for step, path in snapshots:
        summary = stages.eval_stage(recipe, work / f"eval_{step}", path, load_plugins(), progress=False)
        overall = summary["overall"]
        rows.append({"step": step, "n": overall["n"], "PA": overall["PA"], "PA_lo": overall["PA_lo"], "PA_hi": overall["PA_hi"],
                     "CD": overall["CD"], "baseline_PA": summary["baseline_PA"]})
        print(json.dumps(rows[-1]))
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
    steps = [r["step"] for r in rows]
    pa = [100 * r["PA"] for r in rows]
    err = [[p - 100 * r["PA_lo"] for p, r in zip(pa, rows)], [100 * r["PA_hi"] - p for p, r in zip(pa, rows)]]
    ax[0].errorbar(steps, pa, yerr=err, marker="o", capsize=3, label="SARe-Gen (95 % interval)")
    ax[0].plot(steps, [100 * r["baseline_PA"] for r in rows], ls="--", color="gray", label="fragments left in place")
    ax[0].set_xlabel("training step")
    ax[0].set_ylabel("held-out PA (%)")
    ax[0].legend()
    ax[1].plot(steps, [1e3 * r["CD"] for r in rows], marker="o")
    ax[1].set_xlabel("training step")
    ax[1].set_ylabel("held-out CD (×10⁻³)")
    fig.suptitle(f"{Path(args.recipe).name}: held-out metrics along training (n = {len(rows) and summary['overall']['n']})")
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    (args.out.with_suffix(".json")).write_text(json.dumps(rows, indent=1))
    if args.keep is None:
        shutil.rmtree(work, ignore_errors=True)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
