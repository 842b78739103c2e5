"""Run a model over a dataset split: first pass (SARe-Gen), optional SARe-Refine second pass,
optional best-of-N sampling selected by a model-side score, metrics per object and per bucket.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sare.batch import QueryBatch
from sare.data.dataset import FragmentDataset, object_rng
from sare.data.preprocess import Sample, collate, own_frame_points, own_frame_poses
from sare.eval.metrics import aggregate, markdown_table, score_object
from sare.geometry.kabsch import apply_segments
from sare.interfaces import Guide, ObjectVerification, Sampler, Verifier, stable_mask
from sare.model.sare_gen import Prediction, SAReGen
from sare.train.checkpoint import atomic_write_text


@dataclass
class Refiner:
    """SARe-Refine: verify the first pass, then resample guided by the stable subassemblies."""

    verifier: Verifier
    sampler: Sampler

    def __call__(self, model: SAReGen, batch: QueryBatch, first: Prediction, noise: torch.Tensor) -> tuple[Prediction, list[ObjectVerification]]:
        if "contact" not in first.structure or "fracture" not in first.structure:
            from sare.errors import SareError

            raise SareError("eval.refine needs a model trained with both the fracture and the contact heads (model.heads)")
        reports = self.verifier.verify(first.coords, first.structure["fracture"], first.structure["contact"], batch)
        stable = stable_mask(reports, batch)
        second = replace(batch, known=batch.known | stable)
        guide = Guide(mask=batch.query_mask(stable & ~batch.hard), reference=first.coords)
        return model.predict(second, self.sampler, noise, guide), reports


def rigidity_residual(pred: Prediction, batch: QueryBatch) -> torch.Tensor:
    """(B,) mean distance between predicted queries and their best rigid fit: a model-side score."""
    fitted = apply_segments(pred.rotations, pred.translations, batch.coord_in, batch.offset_part)
    err = (fitted - pred.coords).norm(dim=-1)
    return err.new_zeros(batch.num_objects).index_add_(0, batch.query_obj(), err) / batch.obj_counts()


def object_noise(samples: list[Sample], indices: list[int], seed: int, draw: int, device: torch.device) -> torch.Tensor:
    parts = []
    for s, index in zip(samples, indices):
        g = torch.Generator().manual_seed(int(object_rng(seed, 5, draw, index).integers(2**62)))
        parts.append(torch.randn(int(s.counts.sum()), 3, generator=g))
    return torch.cat(parts).to(device)


def _chunks(n: int, size: int) -> Iterator[list[int]]:
    for start in range(0, n, size):
        yield list(range(start, min(n, start + size)))


def split_objects(batch: QueryBatch, pred: Prediction) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per object: (rotations (K,3,3), translations (K,3)) as numpy."""
    out, start = [], 0
    for k in batch.num_parts.tolist():
        out.append((pred.rotations[start : start + k].cpu().double().numpy(), pred.translations[start : start + k].cpu().double().numpy()))
        start += k
    return out


def evaluate(
    model: SAReGen,
    dataset: FragmentDataset,
    sampler: Sampler,
    out_dir: Path,
    *,
    protocol: str = "garf",
    buckets: list[tuple[int, int]] | None = None,
    samples: int = 1,
    refiner: Refiner | None = None,
    batch_size: int = 8,
    seed: int = 0,
    device: torch.device | str = "cpu",
    subset: str | None = None,
    progress: bool = True,
    gallery: int = 0,
) -> dict[str, Any]:
    """Evaluate every object; writes ``results.jsonl``, ``metrics.md``, ``metrics.csv``, ``summary.json``,
    and with ``gallery`` N > 0 the views of the N worst objects and ``gallery.md`` (:mod:`sare.viz.gallery`)."""
    device = torch.device(device)
    buckets = [tuple(b) for b in (buckets or [(2, 20), (21, 50)])]
    model = model.to(device).eval()
    rows: list[dict[str, Any]] = []
    elapsed = 0.0
    for indices in _track(list(_chunks(len(dataset), batch_size)), progress):
        batch_samples = [dataset.get(i) for i in indices]
        batch = collate(batch_samples).to(device)
        begun = time.perf_counter()
        best: list[tuple[float, tuple[np.ndarray, np.ndarray], dict[str, Any]]] = [(float("inf"), None, {}) for _ in indices]  # type: ignore[misc]
        for draw in range(samples):
            noise = object_noise(batch_samples, indices, seed, draw, device)
            pred = model.predict(batch, sampler, noise)
            extra: list[dict[str, Any]] = [{} for _ in indices]
            if refiner is not None:
                pred, reports = refiner(model, batch, pred, object_noise(batch_samples, indices, seed, 1000 + draw, device))
                extra = [{"verification": r.to_dict()} for r in reports]
            score = rigidity_residual(pred, batch).tolist()
            for b, (pose, sc) in enumerate(zip(split_objects(batch, pred), score)):
                if sc < best[b][0]:
                    best[b] = (sc, pose, {**extra[b], "selection_score": sc, "draw": draw})
        elapsed += time.perf_counter() - begun
        for s, (_, (rot, trans), extra) in zip(batch_samples, best):
            pred_T = own_frame_poses(s, rot, trans)
            gt_T = own_frame_poses(s, s.gt_rel[:, :3, :3], s.gt_rel[:, :3, 3])
            points = own_frame_points(s)
            metrics = score_object(points, pred_T, gt_T, protocol=protocol, anchor=s.anchor)
            k = len(s.counts)
            stay = own_frame_poses(s, np.tile(np.eye(3), (k, 1, 1)), np.zeros((k, 3)))  # fragments left where they are
            metrics["baseline_PA"] = score_object(points, stay, gt_T, protocol=protocol, anchor=s.anchor)["PA"]
            rows.append({"name": s.name, "K": k, "subset": subset, "names": s.names, **metrics,
                         "pred_poses": pred_T.tolist(), "gt_poses": gt_T.tolist(), **extra})
    agg = aggregate(rows, buckets)
    summary = {
        "protocol": protocol,
        "overall": agg["groups"]["all"],
        "buckets": {k: v for k, v in agg["groups"].items() if k != "all"},
        "baseline_PA": float(np.mean([r["baseline_PA"] for r in rows])),
        "time_per_object": elapsed / max(1, len(rows)),
        "parameters": sum(p.numel() for p in model.parameters()),
        "samples": samples,
        "refine": refiner is not None,
    }
    out_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out_dir / "results.jsonl", "".join(json.dumps(r) + "\n" for r in rows))
    atomic_write_text(out_dir / "metrics.md", markdown_table(agg))
    from sare.eval.metrics import write_csv

    write_csv(agg, out_dir / "metrics.csv")
    atomic_write_text(out_dir / "summary.json", json.dumps(summary, indent=1))
    if gallery > 0:
        from sare.viz.gallery import write_gallery

        write_gallery(out_dir, rows, dataset, gallery)
    return summary


def _track(chunks: list[list[int]], enabled: bool) -> Iterator[list[int]]:
    if not enabled:
        yield from chunks
        return
    from rich.progress import track

    yield from track(chunks, description="eval")
