"""Held-out PA along training: train a recipe's checkpoint while keeping a snapshot at every
``train.checkpoint_every`` steps, evaluate each snapshot on the eval split, plot PA / CD vs step.

    python benchmarks/learning_curve.py recipes/quickstart.yaml --out docs/learning_curve_pa.png [overrides...]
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
    parser.add_argument("overrides", nargs="*")
    args = parser.parse_intermixed_args()
    recipe = load_recipe(args.recipe, args.overrides)
    stages.data_stage(recipe, load_plugins().registry)
    work = Path(tempfile.mkdtemp(prefix="sare_curve_"))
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
        rows.append({"step": step, "PA": summary["overall"]["PA"], "CD": summary["overall"]["CD"], "baseline_PA": summary["baseline_PA"]})
        print(json.dumps(rows[-1]))
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
    steps = [r["step"] for r in rows]
    ax[0].plot(steps, [100 * r["PA"] for r in rows], marker="o", label="SARe-Gen")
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
    shutil.rmtree(work, ignore_errors=True)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
