"""Reassemble a user's fragments with a trained checkpoint (``sare assemble``).

Fragments arrive in arbitrary frames and units. They are normalised exactly as the training data
was (scale from the fragments' total area, the anchor's frame as the assembled frame), and the
poses are returned in the input units: ``transform`` maps each input piece into the assembled
frame, in which the anchor (and every ``--fixed`` piece) stays where it was given.
"""

from __future__ import annotations

import json
import warnings
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from sare.data.fragments import FragmentSet
from sare.data.mesh_io import SUFFIXES, load_fragment
from sare.data.poses import check_names, read_poses, write_poses
from sare.data.preprocess import Sample, collate, own_frame_poses, pose_object, sample_object
from sare.errors import SareError
from sare.inference import Outcome, Pipeline, Refiner, infer
from sare.interfaces import SurfaceHead
from sare.io import atomic_write_text
from sare.model.checkpoint import load_checkpoint
from sare.outdir import check_fresh, check_utf8, staged_dir
from sare.progress import PROGRESS_SECONDS, Stage, heartbeat
from sare.registry import Registry
from sare.viz import query_views, write_views
from sare.viz.scene import write_merged_ply


@dataclass
class AssembleResult:
    poses: dict[str, np.ndarray]
    anchor: str
    report: dict[str, Any]
    files: list[Path]  # every file written, in ``out``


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
    for p in paths:  # its name keys poses.json and labels the figures
        check_utf8(p.name, "fragment file name")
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
    registrar: str | None = None,
    no_registrar: bool = False,
    flow_check: bool | None = None,
    force: bool = False,
    progress_seconds: float = PROGRESS_SECONDS,
) -> AssembleResult:
    """Assemble ``inputs`` and write ``poses.json``, ``report.json``, ``assembled.ply`` and the
    views of :func:`sare.viz.write_views` into ``out``; ``gt``: a ``gt_poses.json`` drawn in the preview.

    The registrar is the one the checkpoint was evaluated with (``eval.registrar``), unless
    ``registrar`` names another or ``no_registrar`` turns it off; likewise the flow's check of the
    registrar's assembly (``eval.flow_check``) unless ``flow_check`` says otherwise.

    Nothing is written until everything is: the files go to a temporary sibling of ``out``,
    renamed into place under ``out``'s lock (:func:`sare.outdir.staged_dir`); a non-empty ``out``
    is refused unless ``force`` replaces it. A line every ``progress_seconds`` says what runs."""
    check_fresh(out, "--out", force)  # before the model runs; again under the lock when writing
    with heartbeat("assemble", seconds=progress_seconds) as stage:
        return _assemble(inputs, checkpoint, out, registry, refine, samples, fixed, seed, steps, gt, registrar, no_registrar, flow_check,
                         force, stage)


def _assemble(inputs: list[str], checkpoint: Path, out: Path, registry: Registry, refine: bool, samples: int, fixed: list[str] | None, seed: int,
              steps: int | None, gt: Path | None, registrar: str | None, no_registrar: bool, flow_check: bool | None, force: bool,
              stage: Stage) -> AssembleResult:
    stage.now = "reading the fragments"
    paths = piece_paths(inputs)
    fragments = [load_fragment(p, name=p.name) for p in paths]
    names = [f.name for f in fragments]
    gt_poses = None if gt is None else read_poses(gt)
    if gt_poses is not None:
        check_names(gt_poses, names, f"--gt {gt}")
    unknown = sorted(set(fixed or []) - set(names))
    if unknown:
        raise SareError(f"--fixed names {unknown} are not among the fragments {names}")
    stage.now = f"loading {checkpoint}"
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
    registrar_node = None if no_registrar else ({"name": registrar} if registrar else meta.get("registrar"))
    surface = model.surface_head if meta.get("surface_head", True) else None
    checked = bool(meta.get("flow_check", False)) if flow_check is None else flow_check
    pipeline = assembly_pipeline(meta, registry, refine=refine, samples=samples, steps=steps, registrar=registrar_node, surface_head=surface,
                                 flow_check=checked)
    stage.now = f"sampling {samples} assembl{'y' if samples == 1 else 'ies'} of {len(fragments)} fragments" + (" and registering" if registrar_node else "")
    outcome = infer(model, batch, [sample], pipeline, seed=seed, indices=[0], fragment_sets=[fs])[0][0]
    poses_own = own_frame_poses(sample, outcome.rotations, outcome.translations)
    poses = {sample.names[i]: poses_own[i] for i in range(len(sample.names))}
    anchor = sample.names[sample.anchor]
    structure = {"fracture": outcome.frac_prob} if outcome.frac_prob is not None else {}
    trained_upright = not bool(d.get("part_rotation", True))
    if trained_upright:
        warnings.warn(f"{checkpoint} was trained only on fragments in their true orientation (data.part_rotation: false): "
                      "rotated pieces will not be turned; use a checkpoint trained on the rotated task", stacklevel=2)
    report = {
        "anchor": anchor,
        "fixed": list(fixed or []),
        "checkpoint": str(checkpoint),
        "task": "upright fragments (translations only)" if trained_upright else "rotated fragments",
        "selection_score": outcome.selection_score,
        "samples": samples,
        "refine": refine,
        "registrar": registrar_node["name"] if registrar_node else None,
        "flow_check": checked and registrar_node is not None,
        "confidence": fragment_confidence(sample, outcome),
        "contact_probability": outcome.contact_prob.round(4).tolist() if outcome.contact_prob is not None else None,
        "fragment_order": sample.names,
        **outcome.record(),
    }
    if gt_poses is not None:
        report["gt"] = truth_report(fragments, poses, gt_poses, anchor, report["confidence"], str(gt), seed)
    queries, fracture = query_views(sample, structure["fracture"]) if "fracture" in structure else (None, None)
    stage.now = f"writing {out}"
    with staged_dir(out, "--out", force, lock="assembly") as tmp:
        write_poses(tmp / "poses.json", poses, anchor=anchor)
        atomic_write_text(tmp / "report.json", json.dumps(report, indent=1))
        write_merged_ply(tmp / "assembled.ply", fragments, poses)
        views = write_views(tmp, fragments, poses, report, queries=queries, fracture=fracture, gt=gt_poses, title=out.name)
        files = [out / name for name in ("poses.json", "report.json", "assembled.ply")] + [out / p.name for p in views]
    return AssembleResult(poses, anchor, report, files)



def assembly_pipeline(meta: dict[str, Any], registry: Registry, *, refine: bool, samples: int, steps: int | None, registrar: dict[str, Any] | None,
                      surface_head: SurfaceHead | None = None, flow_check: bool = False) -> Pipeline:
    """The inference settings a checkpoint was evaluated with, overridden by the command line."""
    sampler_node = dict(meta["sampler"], **({"steps": steps} if steps else {}))
    sampler = registry.build("sampler", sampler_node, key="eval.sampler")
    refiner = None
    if refine:
        refine_node = dict(meta.get("refine_sampler") or {"name": "refine"})
        refine_node.setdefault("steps", sampler_node.get("steps", 50))
        refiner = Refiner(registry.build("verifier", meta.get("verifier") or {"name": "voxel"}, key="eval.verifier"),
                          registry.build("sampler", refine_node, key="eval.refine_sampler"))
    reg = registry.build("registrar", registrar, key="--registrar") if registrar else None
    return Pipeline(sampler, samples, refiner, reg, structure_time=float(meta.get("structure_time", 0.0)), surface_head=surface_head,
                    flow_check=flow_check)


def truth_report(fragments: list[Any], poses: dict[str, np.ndarray], gt: dict[str, np.ndarray], anchor: str, confidence: dict[str, float],
                 source: str, seed: int, points: int = 5000) -> dict[str, Any]:
    """How right the assembly is, as ``sare score`` (GARF protocol, in the files' units) measures it,
    overall and per fragment (``rmse_r_deg``, ``part_cd``, ``correct``, beside its ``confidence``),
    so confidence can be read against correctness."""
    from sare.data.preprocess import evaluation_points, fragment_area
    from sare.eval.metrics import score_object

    names = [f.name for f in fragments]
    pts = evaluation_points(list(fragments), np.array([fragment_area(f) for f in fragments]), points, seed)
    r = score_object(pts, np.stack([poses[n] for n in names]), np.stack([gt[n] for n in names]), protocol="garf", anchor=names.index(anchor))
    per = {n: {"rmse_r_deg": round(float(r["part_rmse_r"][i]), 4), "part_cd": float(r["part_cd"][i]), "correct": bool(r["part_correct"][i]),
               "confidence": confidence.get(n)} for i, n in enumerate(names)}
    return {"file": source, "protocol": "garf", **{k: r[k] for k in ("PA", "CD", "RMSE_R", "RMSE_T")}, "fragments": per}


def fragment_confidence(sample: Sample, outcome: Outcome) -> dict[str, float]:
    """Per fragment, how sure the pose is: 1 for the anchor and pinned pieces, the registration
    evidence for registered ones, 0 for poses from the flow alone."""
    conf = np.zeros(len(sample.names))
    if outcome.registration is not None:
        conf = np.where(outcome.registration.placed, outcome.registration.confidence, 0.0)
    conf[sample.hard] = 1.0
    return {name: round(float(c), 4) for name, c in zip(sample.names, conf)}
