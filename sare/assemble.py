"""Reassemble a user's fragments with a trained checkpoint (``sare assemble``).

Fragments arrive in arbitrary frames and units. They are normalised exactly as the training data
was (scale from the fragments' total area, the anchor's frame as the assembled frame), and the
poses are returned in the input units: ``transform`` maps each input piece into the assembled
frame, in which the anchor (and every ``--fixed`` piece) stays where it was given.
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from sare.atomic import atomic_write_text
from sare.config import replaces
from sare.data.mesh_io import SUFFIXES, load_fragment
from sare.data.poses import check_names, read_poses, write_poses
from sare.data.preprocess import pose_object, sample_object
from sare.data.sample import Sample, collate, own_frame_poses
from sare.errors import SareError
from sare.fragments import FragmentSet
from sare.inference import Outcome, Pipeline, infer
from sare.model.checkpoint import load_checkpoint
from sare.outdir import check_fresh, check_utf8, staged_dir
from sare.progress import PROGRESS_SECONDS, Stage, heartbeat
from sare.recipe_slots import node_name, plain
from sare.registry import Registry
from sare.settings import InferenceSettings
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
    checkpoint: Path | None,
    out: Path,
    registry: Registry,
    refine: bool | None = None,
    samples: int | None = None,
    fixed: list[str] | None = None,
    seed: int = 0,
    steps: int | None = None,
    gt: Path | None = None,
    registrar: str | None = None,
    no_registrar: bool = False,
    flow_check: bool | None = None,
    facet_prior: bool | None = None,
    flow_seeds: bool | None = None,
    run: Path | None = None,
    force: bool = False,
    progress_seconds: float = PROGRESS_SECONDS,
) -> AssembleResult:
    """Assemble ``inputs`` and write ``poses.json``, ``report.json``, ``assembled.ply`` and the
    views of :func:`sare.viz.write_views` into ``out``; ``gt``: a ``gt_poses.json`` drawn in the preview.

    The inference settings are a run's (``run``: a point folder, its ``resolved.yaml``'s ``eval``
    section; its ``model.safetensors`` unless ``checkpoint`` names another), else the recipe
    defaults; the arguments given (not None) are laid over them (:func:`lay_over`). ``report.json``
    states the settings used and where they came from.

    Nothing is written until everything is: the files go to a temporary sibling of ``out``,
    renamed into place under ``out``'s lock (:func:`sare.outdir.staged_dir`); a non-empty ``out``
    is refused unless ``force`` replaces it. A line every ``progress_seconds`` says what runs."""
    settings, source = run_settings(run)
    settings, flags = lay_over(settings, refine=refine, samples=samples, steps=steps, registrar=registrar, no_registrar=no_registrar,
                               flow_check=flow_check, facet_prior=facet_prior, flow_seeds=flow_seeds)
    checkpoint = checkpoint if checkpoint is not None else run_checkpoint(run)
    if run is None and (checkpoint.parent / "resolved.yaml").is_file():
        warnings.warn(f"{checkpoint}: assembling with the recipe defaults; --run {checkpoint.parent} uses the settings it was evaluated with",
                      stacklevel=2)
    check_fresh(out, "--out", force)  # before the model runs; again under the lock when writing
    with heartbeat("assemble", seconds=progress_seconds) as stage:
        return _assemble(inputs, checkpoint, out, registry, settings, (source, flags), fixed, seed, gt, force, stage)


def _assemble(inputs: list[str], checkpoint: Path, out: Path, registry: Registry, settings: InferenceSettings, origin: tuple[str, list[str]],
              fixed: list[str] | None, seed: int, gt: Path | None, force: bool, stage: Stage) -> AssembleResult:
    source, flags = origin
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
        raise SareError(f"{len(fragments)} fragments, but {checkpoint} supports at most {meta['model']['max_parts']} (model.max_parts): "
                        f"use a checkpoint trained with model.max_parts >= {len(fragments)} (the quickstart's takes 20), or assemble fewer pieces at a time")
    # the test-time budget and allocator, as the evaluation had them (None: the training's)
    allocator = registry.build("allocator", settings.allocator if settings.allocator is not None else d["allocator"], key="data.allocator")
    queries = int(settings.queries or d["queries"])
    fs = FragmentSet(out.name, fragments, poses=None)
    obj = sample_object(fs, allocator, queries, np.random.default_rng(seed), int(d["dense_per_query"]), int(d["min_dense"]), d["frac_tau"])
    pinned = tuple(names.index(n) for n in fixed or [])
    if pinned:  # the assembled frame is the pinned pieces' frame: anchor = the largest pinned piece
        obj = replace(obj, anchor=max(pinned, key=lambda i: len(obj.query_idx[i])))
    sample = pose_object(obj, np.random.default_rng(seed), rotate_parts=False, fixed=pinned, canonical=d.get("canonical", "none"))
    batch = collate([sample])
    pipeline = Pipeline.from_settings(settings, registry, model)
    stage.now = (f"sampling {settings.samples} assembl{'y' if settings.samples == 1 else 'ies'} of {len(fragments)} fragments"
                 + (" and registering" if settings.registrar is not None else ""))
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
        "samples": settings.samples,
        "refine": settings.refine,
        "registrar": node_name(settings.registrar),
        "flow_check": settings.flow_check and settings.registrar is not None,
        "settings": settings.to_dict(),
        "settings_from": {"source": source, "flags": flags},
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


#: where a checkpoint alone takes its inference settings from
DEFAULTS_SOURCE = "recipe defaults (sare.settings.InferenceSettings)"


def run_settings(run: Path | None) -> tuple[InferenceSettings, str]:
    """The ``eval`` settings of a run's point folder (its ``resolved.yaml``), or the recipe
    defaults without one; and where they came from."""
    if run is None:
        return InferenceSettings(), DEFAULTS_SOURCE
    path = Path(run) / "resolved.yaml"
    if not path.is_file():
        raise SareError(f"--run {run}: no resolved.yaml in it; give a point folder of `sare run` (runs/<sweep>/<point>)")
    try:
        doc = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise SareError(f"{path}: invalid YAML ({getattr(exc, 'problem', exc)}); rerun the point with `sare run`") from None
    section = doc.get("recipe", {}).get("eval") if isinstance(doc, dict) and isinstance(doc.get("recipe"), dict) else None
    if not isinstance(section, dict):
        raise SareError(f"{path}: no recipe.eval section; was it written by `sare run`?")
    return InferenceSettings.from_section(section, str(path)), str(path)


def run_checkpoint(run: Path | None) -> Path:
    """A run's point folder's checkpoint (``model.safetensors``, linked there by the eval stage)."""
    if run is None:
        raise SareError("sare assemble needs --run POINT_DIR or --checkpoint model.safetensors")
    return Path(run) / "model.safetensors"


def lay_over(settings: InferenceSettings, *, refine: bool | None = None, samples: int | None = None, steps: int | None = None,
             registrar: str | None = None, no_registrar: bool = False, flow_check: bool | None = None, facet_prior: bool | None = None,
             flow_seeds: bool | None = None) -> tuple[InferenceSettings, list[str]]:
    """``settings`` with the command line's flags over them (None: not given), and the flags that
    were: ``--steps`` sets the sampler's steps, ``--registrar`` names a registrar by the recipe's
    rule (another name replaces the node, the same name keeps its parameters), ``--facet-prior``
    makes the registrar always read ``eval.facet_prior`` (``use: always``; its other values the
    settings', when they have some, else the defaults)."""
    changes: dict[str, Any] = {}
    flags: list[str] = []
    given = {"--refine": refine, "--samples": samples, "--steps": steps, "--registrar": registrar, "--no-registrar": no_registrar or None,
             "--flow-check": flow_check, "--facet-prior": facet_prior, "--flow-seeds": flow_seeds}
    for flag, value in given.items():
        if value is None:
            continue
        flags.append(flag if value is not False else f"--no-{flag[2:]}")
        if flag == "--steps":
            changes["sampler"] = {**plain(settings.sampler), "steps": steps}
        elif flag == "--no-registrar":
            changes["registrar"] = None
        elif flag == "--facet-prior":
            own = settings.facet_prior if isinstance(settings.facet_prior, Mapping) else {}
            changes["facet_prior"] = {**own, "use": "always"} if value else None
        elif flag == "--registrar":
            changes["registrar"] = {"name": registrar} if replaces(settings.registrar, {"name": registrar}) else settings.registrar
        else:
            changes[flag[2:].replace("-", "_")] = value
    return replace(settings, **changes), flags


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
    evidence for registered ones, 0 for poses from the flow alone (SARe-Refine's second pass too)."""
    conf = np.zeros(len(sample.names))
    if outcome.registration is not None:
        conf = np.where(outcome.registration.placed, outcome.registration.confidence, 0.0)
    if outcome.refined:
        conf[list(outcome.refined)] = 0.0
    conf[sample.hard] = 1.0
    return {name: round(float(c), 4) for name, c in zip(sample.names, conf)}
