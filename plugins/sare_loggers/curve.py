"""The learning-curve figure of a training run: smoothed loss terms, and validation PA when the
run validated (else the learning rate)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

LOSS_TERMS = ("loss", "flow", "fracture", "contact")


def smooth(values: Sequence[float], window: int) -> np.ndarray:
    """Bias-corrected exponential moving average with a time constant of ``window`` rows (as
    TensorBoard's smoothing): the first values are not pulled towards zero."""
    beta = 1.0 - 1.0 / max(1, window)
    out, avg = np.empty(len(values)), 0.0
    for i, v in enumerate(values):
        avg = beta * avg + (1 - beta) * float(v)
        out[i] = avg / (1 - beta ** (i + 1)) if beta > 0 else v
    return out


def plot_learning_curve(train: Sequence[Mapping[str, str]], val: Sequence[Mapping[str, str]], out: Path, title: str = "") -> Path:
    """Write ``out`` (PNG) from ``metrics.csv`` rows (``train``) and ``val_metrics.csv`` rows."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = [int(r["step"]) for r in train]
    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 4))
    window = max(1, len(train) // 20)
    for i, key in enumerate(k for k in LOSS_TERMS if train and train[0].get(k, "") != ""):
        values = [float(r[key]) for r in train]
        left.plot(steps, values, color=f"C{i}", alpha=0.25, lw=0.8)
        left.plot(steps, smooth(values, window), color=f"C{i}", label=key)
    left.set(xlabel="step", ylabel=f"loss (EMA over {window} rows)", yscale="log", title=f"training losses {title}".strip())
    left.legend()
    if val and "PA" in val[0]:
        right.plot([int(r["step"]) for r in val], [100 * float(r["PA"]) for r in val], marker="o")
        right.set(xlabel="step", ylabel="validation PA (%)", title=f"validation PA ({len(val)} evaluations)")
    else:
        right.plot(steps, [float(r["lr"]) for r in train], color="gray")
        right.set(xlabel="step", ylabel="learning rate", title="no validation (train.val_every)")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(out)
    return out
