"""Validation during training: the evaluator's metrics (PA, CD, ...) and the loss terms on a fixed
subset of held-out objects, and the choice of the best checkpoint by one of them. It measures the
flow model itself: one sample, no SARe-Refine pass, no registrar.

Validation draws its noise from per-object seeds and runs inside :func:`torch.random.fork_rng`,
so it leaves training (and a resumed run's replay) exactly as it would be without it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import torch

from sare.data.dataset import VALIDATION_NOISE_STREAM, FragmentDataset, object_rng
from sare.data.sample import collate
from sare.errors import ConfigError
from sare.eval.metrics import METRICS
from sare.eval.tables import STRUCTURE_TITLES
from sare.inference import Pipeline
from sare.model.sare_gen import SAReGen
from sare.precision import autocast

MODES = ("max", "min")


def metric_names(protocol: str, model: SAReGen) -> tuple[str, ...]:
    """What a validation reports: the protocol's metrics, the structure heads' metrics
    (``fracture_AUROC``, ``contact_AP``, ...), then the model's loss terms."""
    heads = tuple(model.heads.keys())
    return (*METRICS[protocol], *(k for k in STRUCTURE_TITLES if k.split("_")[0] in heads), "loss", "flow", *heads)


def best_mode(metric: str, mode: str | None) -> str:
    """``max`` or ``min``; by default PA is maximised and every other metric minimised."""
    if mode is None:
        return "max" if metric == "PA" else "min"
    if mode not in MODES:
        raise ConfigError(f"train.best_mode: '{mode}' is not one of {', '.join(MODES)} (or null: max for PA, min otherwise)")
    return mode


def improves(value: float, best: float | None, mode: str) -> bool:
    """Whether ``value`` beats ``best`` (None: nothing yet); NaN never does."""
    if math.isnan(value):
        return False
    return best is None or (value > best if mode == "max" else value < best)


@dataclass
class Validator:
    """Evaluates a model on ``dataset`` (the fixed subset) through :func:`sare.eval.evaluator.evaluate`;
    the evaluator's files of the latest validation are kept in ``directory``."""

    dataset: FragmentDataset
    pipeline: Pipeline  # the flow alone: its sampler, precision and structure time
    directory: Path
    protocol: str = "garf"
    batch_size: int = 8
    seed: int = 0

    def __call__(self, model: SAReGen, device: torch.device) -> dict[str, float]:
        from sare.eval.evaluator import evaluate

        with torch.random.fork_rng(devices=[device] if device.type == "cuda" else []):
            summary = evaluate(model, self.dataset, self.pipeline, self.directory, protocol=self.protocol, batch_size=self.batch_size,
                               seed=self.seed, device=device, progress=False)
            with autocast(self.pipeline.precision, device):
                losses = self.losses(model, device)
        found = {**summary["overall"], **summary.get("structure", {}).get("all", {})}
        scores = {k: float(v) for k, v in found.items() if k != "n" and isinstance(v, (int, float))}
        return {**scores, **losses}

    @torch.no_grad()
    def losses(self, model: SAReGen, device: torch.device) -> dict[str, float]:
        """Loss terms averaged over the subset, with the same noise and time-step at every validation."""
        model.eval()
        totals: dict[str, float] = {}
        for start in range(0, len(self.dataset), self.batch_size):
            indices = list(range(start, min(len(self.dataset), start + self.batch_size)))
            samples = [self.dataset.get(i) for i in indices]
            noise, ts = [], []
            for s, index in zip(samples, indices):
                g = torch.Generator().manual_seed(int(object_rng(self.seed, VALIDATION_NOISE_STREAM, index).integers(2**62)))
                ts.append(model.sample_t(1, g, torch.device("cpu")))
                noise.append(torch.randn(int(s.counts.sum()), 3, generator=g))
            terms = model.loss(collate(samples).to(device), torch.cat(noise).to(device), torch.cat(ts).to(device))
            for key, value in terms.items():
                totals[key] = totals.get(key, 0.0) + float(value) * len(indices)
        return {k: v / len(self.dataset) for k, v in totals.items()}
