"""The real dev table (issue 33 item 4): every real fracture scrambled several times, assembled by a
checkpoint the way ``sare assemble`` does, scored with the GARF protocol as ``sare score`` does.

    python benchmarks/real_table.py --run runs/quickstart/default \\
        [--data ../shared/data/real/rpf_demo] [--split FILE] [--only NAME] [--scrambles 5] \\
        [--work runs/real_table] [--labels predicted,oracle_fracture,oracle] [--facet-prior] [--json FILE]

A case is every folder under ``--data`` that holds piece files (OBJ/PLY/STL meshes or point
clouds); ``--split`` keeps the fractures of the objects a ``data_split`` file lists (a generated
held-out set), ``--only`` the cases whose name contains a string. Scramble ``s`` of a case is ``sare data scramble CASE --seed s`` (every piece, the anchor
too, under a random rotation and translation). ``--labels predicted`` (the default) assembles with
:func:`sare.assemble.assemble` itself; the other values of ``eval.registrar_labels`` (``oracle``:
ground-truth per-pair patches and contacts, ``oracle_fracture``: ground-truth fracture samples and
contacts, ``predicted_contact``, ``predicted_fracture``, ``none``) run the same inference path with
the registrar told that instead, which separates what the heads get wrong from what the
registrar's search and acceptance get wrong. The leave-in-place row scores identity poses.

Per case and labels: PA with a bootstrap 95 % interval over scrambles, RMSE(R) (degrees), RMSE(T),
the mean confidence of the free pieces (``report.json``), seconds per assembly, and how many
scrambles had every piece right (PA = 1). Every assembly's result is kept under ``--work`` and
reused, so an interrupted run resumes.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
import warnings
from dataclasses import replace
from pathlib import Path
from typing import Any
from unittest import mock

import numpy as np

import sare.assemble as assemble_module
from sare.assemble import assemble, fragment_confidence, piece_paths, run_settings
from sare.atomic import atomic_write_text
from sare.cli.score_cmd import score_instance
from sare.data.mesh_io import SUFFIXES, load_fragment
from sare.data.poses import read_poses, write_poses
from sare.data.preprocess import fragment_area, pose_object, sample_object
from sare.data.sample import Sample, collate, own_frame_poses
from sare.data.scramble import GT_FILE, scramble_fracture
from sare.eval.intervals import bootstrap_ci
from sare.fragments import FragmentSet
from sare.inference import LABELS, Pipeline, infer
from sare.model.checkpoint import load_checkpoint
from sare.plugins import load_plugins
from sare.registry import Registry

DEFAULT_DATA = Path("../shared/data/real/rpf_demo")  # beside the checkout, as the issue places it
PROTOCOL, EVAL_POINTS, EVAL_SEED = "garf", 5000, 0


def find_cases(root: Path, split: Path | None = None) -> list[Path]:
    """Every folder under ``root`` holding piece files, sorted; with ``split`` (a Breaking Bad
    ``data_split`` file of object folders), only the fractures of the objects it lists."""
    folders = {p.parent for p in root.rglob("*") if p.suffix.lower() in SUFFIXES and p.is_file()}
    if split is not None:
        objects = {(root / line.strip()).resolve() for line in split.read_text().splitlines() if line.strip()}
        folders = {f for f in folders if f.resolve().parent in objects}
    return sorted(folders)


def case_name(root: Path, case: Path) -> str:
    """``everyday/everyday/BeerBottle/<hash>/fractured_37`` -> ``BeerBottle/fractured_37``,
    ``modelnet/modelnet/plant/11812/fracture_0`` -> ``plant/11812/fracture_0``."""
    parts = [p for p in case.relative_to(root).parts[-4:] if len(p) < 20]  # no 32-digit hashes
    return "/".join(parts[-3:])


def scrambled(case: Path, work: Path, seed: int) -> Path:
    """The scrambled instance of ``case`` for ``seed`` (written once)."""
    out = work / "instances" / f"s{seed}"
    if not (out / GT_FILE).is_file():
        scramble_fracture(case, out, seed=seed, rotate=True, force=True)
    return out


def anchor_relative_poses(fragments: list, gt: dict[str, np.ndarray]) -> np.ndarray:
    """Ground-truth poses that map each piece into the anchor's own frame (the frame the
    assembly is expressed in, since ``sare assemble`` keeps the anchor where it was given)."""
    anchor = int(np.argmax([fragment_area(f) for f in fragments]))
    poses = np.stack([gt[f.name] for f in fragments])
    return np.linalg.inv(poses[anchor]) @ poses


def instance_sample(instance: Path, meta: dict[str, Any], registry: Registry, seed: int = 0) -> tuple[Sample, FragmentSet]:
    """The model's input for one scrambled instance exactly as ``sare assemble`` builds it (the
    same samples; no poses: every piece as given), with the ground-truth fracture labels,
    contacts, partners and input -> assembled poses (``gt_rel``) of its ``gt_poses.json``
    carried alongside; and the fragment set (pieces as given, no poses) the registrar samples."""
    paths = piece_paths([str(instance)])
    fragments = [load_fragment(p, name=p.name) for p in paths]
    d = meta["data"]
    allocator = registry.build("allocator", d["allocator"], key="data.allocator")
    relative = anchor_relative_poses(fragments, read_poses(instance / GT_FILE))
    posed = sample_object(FragmentSet(instance.name, fragments, relative), allocator, int(d["queries"]), np.random.default_rng(seed),
                          int(d["dense_per_query"]), int(d["min_dense"]), d["frac_tau"])
    sample = pose_object(replace(posed, poses=None), np.random.default_rng(seed), rotate_parts=False, canonical=d.get("canonical", "none"))
    gt_rel = np.tile(np.eye(4), (len(fragments), 1, 1))
    for i in range(len(fragments)):
        rot = relative[i][:3, :3]
        gt_rel[i][:3, :3] = rot
        gt_rel[i][:3, 3] = (rot @ sample.input_center[i] + relative[i][:3, 3] - sample.anchor_center) / sample.scale
    return replace(sample, gt_rel=gt_rel), FragmentSet(instance.name, fragments, poses=None)


def checkpoint_pipeline(model: Any, run: Path | None, registry: Registry, labels: str = "predicted", registrar: bool = True) -> Pipeline:
    """The pipeline ``sare assemble --run RUN`` runs (the point's eval settings: registrar, surface
    head, flow check), with the registrar told ``labels``; ``registrar=False``: the flow alone."""
    settings, _ = run_settings(run)
    settings = replace(settings, registrar_labels=labels) if registrar else replace(settings, registrar=None, flow_check=False)
    return Pipeline.from_settings(settings, registry, model)


def labelled_assembly(instance: Path, model: Any, meta: dict[str, Any], run: Path | None, registry: Registry, labels: str, seed: int = 0
                      ) -> tuple[dict[str, np.ndarray], dict[str, float]]:
    """``sare assemble``'s path with the registrar told ``labels`` (ground truth from the
    instance's ``gt_poses.json``): the poses in the files' frames and the confidence per piece."""
    sample, fs = instance_sample(instance, meta, registry, seed)
    pipeline = checkpoint_pipeline(model, run, registry, labels)
    outcome = infer(model, collate([sample]), [sample], pipeline, seed=seed, indices=[0], fragment_sets=[fs])[0][0]
    own = own_frame_poses(sample, outcome.rotations, outcome.translations)
    return {sample.names[i]: own[i] for i in range(len(sample.names))}, fragment_confidence(sample, outcome)


def run_one(instance: Path, out: Path, checkpoint: Path, run: Path | None, registry: Registry, labels: str,
            loaded: tuple[Any, dict[str, Any]] | None, facet_prior: bool | None = None) -> dict[str, Any]:
    """Assemble and score one scrambled instance (cached in ``out/result.json``)."""
    done = out / "result.json"
    if done.is_file():
        return json.loads(done.read_text())
    start = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if labels == "predicted":
            with mock.patch.object(assemble_module, "write_views"), mock.patch.object(assemble_module, "write_merged_ply"):
                result = assemble([str(instance)], checkpoint, out, registry, seed=0, run=run, force=True,  # the pictures are not needed here
                                  facet_prior=facet_prior)
            poses, confidence, anchor = result.poses, result.report["confidence"], result.anchor
        else:
            assert loaded is not None
            poses, confidence = labelled_assembly(instance, *loaded, run, registry, labels)
            anchor = max(confidence, key=lambda n: (confidence[n], n))  # the anchor's confidence is 1
            out.mkdir(parents=True, exist_ok=True)
            write_poses(out / "poses.json", poses)
    seconds = time.perf_counter() - start
    scores = score_instance(instance, out / "poses.json", instance / GT_FILE, PROTOCOL, EVAL_POINTS, EVAL_SEED)
    free = [c for n, c in confidence.items() if n != scores["anchor"]]
    row = {"PA": scores["PA"], "RMSE_R": scores["RMSE_R"], "RMSE_T": scores["RMSE_T"], "CD": scores["CD"], "part_correct": scores["part_correct"],
           "confidence": float(np.mean(free)) if free else 1.0, "confidence_per_piece": confidence, "seconds": seconds,
           "anchor": scores["anchor"], "assembly_anchor": anchor}
    atomic_write_text(done, json.dumps(row, indent=1))
    return row


def leave_in_place(instance: Path, out: Path) -> dict[str, Any]:
    """Identity poses (every piece left where the scramble put it), scored."""
    out.mkdir(parents=True, exist_ok=True)
    names = [p.name for p in piece_paths([str(instance)])]
    write_poses(out / "poses.json", {n: np.eye(4) for n in names})
    scores = score_instance(instance, out / "poses.json", instance / GT_FILE, PROTOCOL, EVAL_POINTS, EVAL_SEED)
    return {k: scores[k] for k in ("PA", "RMSE_R", "RMSE_T", "CD")}


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    pa = np.array([r["PA"] for r in rows])
    lo, hi = bootstrap_ci(pa)
    out = {"n": len(rows), "PA": float(pa.mean()), "PA_lo": lo, "PA_hi": hi, "all_right": int(np.sum(pa >= 1.0 - 1e-9))}
    for key in ("RMSE_R", "RMSE_T", "confidence", "seconds"):
        if all(key in r for r in rows):
            out[key] = float(np.mean([r[key] for r in rows]))
    return out


def _cells(s: dict[str, Any]) -> str:
    conf = f"{s['confidence']:.2f}" if "confidence" in s else "–"
    sec = f"{s['seconds']:.1f}" if "seconds" in s else "–"
    right = f"{s['all_right']}/{s['n']}"
    return (f"{100 * s['PA']:.1f} [{100 * s['PA_lo']:.1f}, {100 * s['PA_hi']:.1f}] | {s['RMSE_R']:.1f} | {s['RMSE_T']:.3f} | {conf} | {sec} | "
            f"{right}")


def markdown(doc: dict[str, Any]) -> str:
    lines = [f"Checkpoint `{doc['checkpoint']}`, {doc['scrambles']} scrambles per case (seeds 0–{doc['scrambles'] - 1}), "
             f"GARF protocol ({EVAL_POINTS} evaluation points); PA with a bootstrap 95 % interval over scrambles; "
             "confidence = mean over the free pieces (report.json); seconds = one assembly on this machine.", ""]
    for labels, table in doc["tables"].items():
        lines += [f"Registrar labels: `{labels}`", "",
                  "| case | K | PA (%) [95 % CI] | RMSE(R) (°) | RMSE(T) | confidence | s / assembly | all pieces right | PA left in place (%) |",
                  "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
        for case, s in table["cases"].items():
            lines.append(f"| {case} | {doc['K'][case]} | {_cells(s)} | {100 * doc['leave_in_place']['cases'][case]['PA']:.1f} |")
        lines.append(f"| **all cases** | – | {_cells(table['all'])} | – |")  # n: the scrambles done
        base = doc["leave_in_place"]["all"]
        lines.append(f"| leave in place (all cases) | – | {100 * base['PA']:.1f} [{100 * base['PA_lo']:.1f}, {100 * base['PA_hi']:.1f}] | "
                     f"{base['RMSE_R']:.1f} | {base['RMSE_T']:.3f} | – | – | {base['all_right']}/{base['n']} | – |")
        lines.append("")
    return "\n".join(lines)


def build(args: argparse.Namespace) -> dict[str, Any]:
    registry = load_plugins().registry
    root = args.data.resolve()
    cases = [c for c in find_cases(root, args.split) if args.only in case_name(root, c)]
    if not cases:
        sys.exit(f"real_table.py: no piece files under --data {root}")
    labels_list = [s for s in args.labels.split(",") if s]
    bad = [s for s in labels_list if s not in LABELS]
    if bad:
        sys.exit(f"real_table.py: --labels {','.join(bad)}: not among {', '.join(LABELS)}")
    if args.facet_prior and labels_list != ["predicted"]:
        sys.exit("real_table.py: --facet-prior goes with --labels predicted (sare assemble's path) only")
    loaded = load_checkpoint(args.checkpoint, registry) if any(s != "predicted" for s in labels_list) else None
    names = {case: case_name(root, case) for case in cases}
    doc: dict[str, Any] = {"checkpoint": str(args.checkpoint), "data": str(root), "scrambles": args.scrambles, "facet_prior": args.facet_prior, "K": {}, "tables": {},
                           "leave_in_place": {"cases": {}}, "rows": {}}
    base_rows: list[dict[str, Any]] = []
    instances: dict[str, list[Path]] = {}
    for case in cases:
        work = args.work / names[case].replace("/", "__")
        instances[names[case]] = [scrambled(case, work, s) for s in range(args.scrambles)]
        doc["K"][names[case]] = len(piece_paths([str(case)]))
        rows = [leave_in_place(inst, work / "leave_in_place" / inst.name) for inst in instances[names[case]]]
        doc["leave_in_place"]["cases"][names[case]] = summarise(rows)
        base_rows += rows
    doc["leave_in_place"]["all"] = summarise(base_rows)
    for labels in labels_list:
        table: dict[str, Any] = {"cases": {}}
        pooled = []
        for case in cases:
            name = names[case]
            work = args.work / name.replace("/", "__")
            rows = []
            for inst in instances[name]:
                folder = work / (f"{labels}_facet" if args.facet_prior else labels) / inst.name
                if args.cached and not (folder / "result.json").is_file():
                    continue
                row = run_one(inst, folder, args.checkpoint, args.run, registry, labels, loaded, args.facet_prior or None)
                rows.append(row)
                print(f"{labels} {name} {inst.name}: PA {row['PA']:.3f} RMSE(R) {row['RMSE_R']:.1f} conf {row['confidence']:.2f} "
                      f"{row['seconds']:.1f} s", flush=True)
            if not rows:
                continue
            table["cases"][name] = summarise(rows)
            doc["rows"][f"{labels}/{name}"] = rows
            pooled += rows
        if pooled:
            table["all"] = summarise(pooled)
            doc["tables"][labels] = table
    return doc


def commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True,
                              cwd=Path(__file__).parent).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", type=Path, default=None, help="a point folder of `sare run`: its checkpoint and eval settings (as `sare assemble --run`)")
    parser.add_argument("--checkpoint", type=Path, default=None, help="model.safetensors (default: the --run folder's)")
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA, help="folder of real fractures (default: ../shared/data/real/rpf_demo)")
    parser.add_argument("--split", type=Path, default=None, help="only the objects a data_split file lists (generated held-out sets)")
    parser.add_argument("--only", default="", help="only the cases whose name contains this (to run cases in parallel processes)")
    parser.add_argument("--scrambles", type=int, default=5, help="scrambles per case (seeds 0..N-1, default 5)")
    parser.add_argument("--work", type=Path, default=Path("runs/real_table"), help="instances and per-assembly results (reused)")
    parser.add_argument("--labels", default="predicted", help=f"comma-separated registrar labels, of {', '.join(LABELS)}")
    parser.add_argument("--json", type=Path, default=None, help="also write the numbers as JSON here")
    parser.add_argument("--facet-prior", action="store_true", help="`sare assemble --facet-prior` (labels predicted only)")
    parser.add_argument("--cached", action="store_true", help="tabulate only the assemblies already done under --work (n per case as found)")
    args = parser.parse_args()
    if args.scrambles < 1:
        sys.exit("real_table.py: --scrambles must be at least 1")
    if args.checkpoint is None:
        if args.run is None:
            sys.exit("real_table.py: give --run POINT_DIR (or --checkpoint with the recipe defaults)")
        args.checkpoint = args.run / "model.safetensors"
    if not args.checkpoint.is_file():
        sys.exit(f"real_table.py: --checkpoint {args.checkpoint}: no such file")
    doc = build(args)
    doc["commit"] = commit()
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(args.json, json.dumps(doc, indent=1) + "\n")
    print(markdown(doc), end="")


if __name__ == "__main__":
    main()
