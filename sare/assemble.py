"""Reassemble a user's fragments with a trained checkpoint (``sare assemble``).

Fragments arrive in arbitrary frames and units. They are normalised exactly as the training data
was (scale from the fragments' total area, the anchor's frame as the assembled frame), and the
poses are returned in the input units: ``transform`` maps each input piece into the assembled
frame, in which the anchor (and every ``--fixed`` piece) stays where it was given.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sare.data.fragments import FragmentSet
from sare.data.mesh_io import SUFFIXES, load_fragment
from sare.data.preprocess import collate, own_frame_poses, pose_object, sample_object
from sare.errors import SareError
from sare.eval.evaluator import Refiner, object_noise, rigidity_residual, split_objects
from sare.eval.poses import check_names, read_poses, write_poses
from sare.registry import Registry
from sare.stages import load_checkpoint
from sare.train.checkpoint import atomic_write_text
from sare.viz import query_views, write_views
from sare.viz.scene import write_merged_ply


@dataclass
class AssembleResult:
    poses: dict[str, np.ndarray]
    anchor: str
    report: dict[str, Any]


def piece_paths(inputs: list[str]) -> list[Path]:
    """Expand folders into their OBJ/PLY/STL files; keep explicit files in the given order."""
    paths: list[Path] = []
    for item in inputs:
        p = Path(item)
        if p.is_dir():
            paths += sorted(q for q in p.iterdir() if q.suffix.lower() in SUFFIXES)
        elif p.is_file():
            paths.append(p)
        else:
            raise SareError(f"fragment file not found: {p}")
    names = [p.name for p in paths]
    if len(set(names)) != len(names):
        raise SareError(f"fragment file names must be unique (poses.json is keyed by name): {sorted(names)}")
    if len(paths) < 2:
        raise SareError(f"need at least 2 fragment files, got {len(paths)}")
    return paths


def assemble(
    inputs: list[str],
    checkpoint: Path,
    out: Path,
    registry: Registry,
    refine: bool = False,
    samples: int = 1,
    fixed: list[str] | None = None,
    seed: int = 0,
    steps: int | None = None,
    gt: Path | None = None,
) -> AssembleResult:
    """Assemble ``inputs`` and write ``poses.json``, ``report.json``, ``assembled.ply`` and the
    views of :func:`sare.viz.write_views` into ``out``; ``gt``: a ``gt_poses.json`` drawn in the preview."""
    paths = piece_paths(inputs)
    fragments = [load_fragment(p, name=p.name) for p in paths]
    names = [f.name for f in fragments]
    gt_poses = None if gt is None else read_poses(gt)
    if gt_poses is not None:
        check_names(gt_poses, names, f"--gt {gt}")
    unknown = sorted(set(fixed or []) - set(names))
    if unknown:
        raise SareError(f"--fixed names {unknown} are not among the fragments {names}")
    model, meta = load_checkpoint(checkpoint, registry)
    d = meta["data"]
    if len(fragments) > int(meta["model"]["max_parts"]):
        raise SareError(f"{len(fragments)} fragments, but the checkpoint supports at most {meta['model']['max_parts']} (model.max_parts)")
    allocator = registry.build("allocator", d["allocator"], key="data.allocator")
    fs = FragmentSet(out.name, fragments, poses=None)
    obj = sample_object(fs, allocator, int(d["queries"]), np.random.default_rng(seed), int(d["dense_per_query"]), int(d["min_dense"]), d["frac_tau"])
    pinned = tuple(names.index(n) for n in fixed or [])
    if pinned:  # the assembled frame is the pinned pieces' frame: anchor = the largest pinned piece
        obj = replace(obj, anchor=max(pinned, key=lambda i: len(obj.query_idx[i])))
    sample = pose_object(obj, np.random.default_rng(seed), rotate_parts=False, fixed=pinned, canonical=d.get("canonical", "none"))
    batch = collate([sample])
    sampler_node = dict(meta["sampler"], **({"steps": steps} if steps else {}))
    sampler = registry.build("sampler", sampler_node, key="eval.sampler")
    refiner = None
    if refine:
        refiner = Refiner(registry.build("verifier", {"name": "voxel"}, key="eval.verifier"),
                          registry.build("sampler", {"name": "refine", "steps": sampler_node.get("steps", 50)}, key="eval.refine_sampler"))
    best, verification = None, None
    for draw in range(samples):
        pred = model.predict(batch, sampler, object_noise([sample], [0], seed, draw, torch.device("cpu")))
        report = None
        if refiner is not None:
            pred, reports = refiner(model, batch, pred, object_noise([sample], [0], seed, 1000 + draw, torch.device("cpu")))
            report = reports[0].to_dict()
        score = float(rigidity_residual(pred, batch)[0])
        if best is None or score < best[0]:
            best, verification = (score, pred), report
    assert best is not None
    rot, trans = split_objects(batch, best[1])[0]
    poses_own = own_frame_poses(sample, rot, trans)
    poses = {sample.names[i]: poses_own[i] for i in range(len(sample.names))}
    anchor = sample.names[sample.anchor]
    structure = {k: v.cpu().numpy() for k, v in best[1].structure.items()}
    report = {
        "anchor": anchor,
        "fixed": list(fixed or []),
        "checkpoint": str(checkpoint),
        "selection_score": best[0],
        "samples": samples,
        "refine": refine,
        "contact_probability": structure["contact"][0].round(4).tolist() if "contact" in structure else None,
        "fragment_order": sample.names,
        "verification": verification,
    }
    out.mkdir(parents=True, exist_ok=True)
    write_poses(out / "poses.json", poses, anchor=anchor)
    atomic_write_text(out / "report.json", json.dumps(report, indent=1))
    write_merged_ply(out / "assembled.ply", fragments, poses)
    queries, fracture = query_views(sample, structure["fracture"]) if "fracture" in structure else (None, None)
    write_views(out, fragments, poses, report, queries=queries, fracture=fracture, gt=gt_poses, title=out.name)
    return AssembleResult(poses, anchor, report)

