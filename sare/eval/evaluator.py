"""Run a model over a dataset split: first pass (SARe-Gen), optional SARe-Refine second pass,
optional best-of-N sampling selected by a model-side score, metrics per object and per bucket.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor
from contextlib import AbstractContextManager, nullcontext
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sare.atomic import atomic_write_text
from sare.batch import QueryBatch
from sare.data.dataset import FragmentDataset
from sare.data.sample import Sample, collate, own_frame_poses
from sare.eval.calibration import free_fragments
from sare.eval.metrics import (
    VARIANT,
    aggregate,
    auroc,
    json_safe,
    score_object,
    structure_metrics,
    structure_record,
)
from sare.eval.tables import markdown_table, write_csv
from sare.inference import Pipeline, infer
from sare.interfaces import Registrar
from sare.model.sare_gen import Prediction, SAReGen
from sare.progress import PROGRESS_SECONDS, track
from sare.workers import process_pool


def registration_summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """How the registrar did over the free fragments: share placed, PA of placed and unplaced
    ones, and how well its per-fragment confidence separates right from wrong poses (AUROC)."""
    free = free_fragments(rows)
    conf_a, correct_a, placed_a = free.confidence, free.correct, free.placed
    both = 0 < correct_a.sum() < len(correct_a)
    return {
        "fragments": len(conf_a),
        "placed_share": float(placed_a.mean()) if len(conf_a) else 0.0,
        "PA_placed": float(correct_a[placed_a].mean()) if placed_a.any() else None,
        "PA_unplaced": float(correct_a[~placed_a].mean()) if (~placed_a).any() else None,
        "confidence_auroc": auroc(conf_a, correct_a.astype(float)) if both else None,
    }


def _chunks(n: int, size: int) -> Iterator[list[int]]:
    for start in range(0, n, size):
        yield list(range(start, min(n, start + size)))


def score_sample(s: Sample, rot: np.ndarray, trans: np.ndarray, protocol: str) -> tuple[dict[str, Any], np.ndarray, np.ndarray]:
    """Score one object's predicted normalised input->assembled poses on its fixed evaluation
    points, exactly as ``sare score`` scores the returned own-frame poses: ``(metrics (with
    baseline_PA, fragments left where they are), pred own-frame poses, GT own-frame poses)``."""
    if s.eval_points is None:
        raise ValueError(f"{s.name}: the dataset drew no evaluation points (PrepConfig.eval_points must be > 0)")
    pred_T = own_frame_poses(s, rot, trans)
    gt_T = s.gt_poses  # as the dataset gives them, bit for bit what `sare score` reads
    metrics = score_object(s.eval_points, pred_T, gt_T, protocol=protocol, anchor=s.anchor)
    k = len(s.counts)
    stay = own_frame_poses(s, np.tile(np.eye(3), (k, 1, 1)), np.zeros((k, 3)))
    metrics["baseline_PA"] = score_object(s.eval_points, stay, gt_T, protocol=protocol, anchor=s.anchor)["PA"]
    return metrics, pred_T, gt_T


def object_structure(pred: Prediction, batch: QueryBatch, samples: list[Sample]) -> list[dict[str, Any]]:
    """Per object, the structure heads' outputs next to their labels (:func:`structure_record`)."""
    frac = pred.structure.get("fracture")
    contact = pred.structure.get("contact")
    frac_np = frac.detach().cpu().double().numpy() if frac is not None else None
    contact_np = contact.detach().cpu().double().numpy() if contact is not None else None
    ends = batch.offset_obj.cpu().tolist()
    out = []
    for b, s in enumerate(samples):
        start = ends[b - 1] if b else 0
        out.append(structure_record(len(s.counts), None if frac_np is None else frac_np[start : ends[b]], s.frac_label,
                                    None if contact_np is None else contact_np[b], s.contact))
    return out


def evaluate(
    model: SAReGen,
    dataset: FragmentDataset,
    pipeline: Pipeline,
    out_dir: Path,
    *,
    protocol: str = "garf",
    buckets: list[tuple[int, int]] | None = None,
    gallery: int = 0,
    batch_size: int = 8,
    seed: int = 0,
    device: torch.device | str = "cpu",
    subset: str | None = None,
    progress: bool = True,
    progress_seconds: float = PROGRESS_SECONDS,
) -> dict[str, Any]:
    """Evaluate every object with ``pipeline`` (:meth:`Pipeline.from_settings`); writes ``results.jsonl``,
    ``metrics.md``, ``metrics.csv``, ``summary.json``, and with ``gallery`` N > 0 the views of the N
    worst objects and ``gallery.md`` (:mod:`sare.eval.gallery`). With ``pipeline.workers`` > 1 the
    registrar runs a batch's objects in that many processes (same results).
    ``progress``: a bar in a terminal, else a line every ``progress_seconds``."""
    device = torch.device(device)
    buckets = [tuple(b) for b in (buckets or [(2, 20), (21, 50)])]
    model = model.to(device).eval()
    rows: list[dict[str, Any]] = []
    structure: list[dict[str, Any]] = []
    elapsed = 0.0
    registrar = pipeline.registrar
    with _registrar_pool(registrar, pipeline.workers) as executor:
        if executor is not None:
            pipeline = replace(pipeline, executor=executor)
        for indices in track(list(_chunks(len(dataset), batch_size)), "eval", progress, progress_seconds):
            batch_samples = [dataset.get(i) for i in indices]
            batch = collate(batch_samples).to(device)
            fragment_sets = [dataset.reader.read(dataset.items[i]) for i in indices] if registrar is not None else None
            begun = time.perf_counter()
            outcomes, pred = infer(model, batch, batch_samples, pipeline, seed=seed, indices=indices, fragment_sets=fragment_sets)
            elapsed += time.perf_counter() - begun
            structure.extend(object_structure(pred, batch, batch_samples))
            for s, outcome in zip(batch_samples, outcomes):
                metrics, pred_T, gt_T = score_sample(s, outcome.rotations, outcome.translations, protocol)
                rows.append({"name": s.name, "K": len(s.counts), "subset": subset, "names": s.names, **metrics,
                             "pred_poses": pred_T.tolist(), "gt_poses": gt_T.tolist(), **outcome.record()})
    agg = aggregate(rows, buckets)
    heads = structure_metrics(structure, buckets) if any(r["frac_prob"] is not None or r["contact_prob"] is not None for r in structure) else {}
    summary = {
        "protocol": protocol,
        "variant": VARIANT[protocol],
        "overall": agg["groups"]["all"],
        "buckets": {k: v for k, v in agg["groups"].items() if k != "all"},
        "structure": heads,
        "baseline_PA": float(np.mean([r["baseline_PA"] for r in rows])),
        "time_per_object": elapsed / max(1, len(rows)),
        "parameters": sum(p.numel() for p in model.parameters()),
        "samples": pipeline.samples,
        "refine": pipeline.refiner is not None,
        "registrar": type(registrar).__name__ if registrar is not None else None,
        "registration": registration_summary(rows) if registrar is not None else None,
        "registrar_labels": pipeline.labels if registrar is not None else None,
        "surface_head": pipeline.surface_head is not None,
    }
    out_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out_dir / "results.jsonl", "".join(json.dumps(r) + "\n" for r in rows))
    atomic_write_text(out_dir / "metrics.md", markdown_table(agg, heads))
    write_csv(agg, out_dir / "metrics.csv")
    atomic_write_text(out_dir / "summary.json", json.dumps(json_safe(summary), indent=1))
    if gallery > 0:
        from sare.eval.gallery import write_gallery

        write_gallery(out_dir, rows, dataset, gallery)
    return summary


def _registrar_pool(registrar: Registrar | None, workers: int) -> AbstractContextManager[ProcessPoolExecutor | None]:
    """Worker processes for the registrar when there is one and ``workers`` > 1 (else None),
    sharing the cores (:func:`sare.workers.process_pool`)."""
    if registrar is None or workers < 2:
        return nullcontext()
    return process_pool(workers)
