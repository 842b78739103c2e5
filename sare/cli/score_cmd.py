"""``sare score``: evaluate any method's predicted poses against ground truth (DESIGN §6).

One instance is a folder of pieces plus ``gt_poses.json`` (what ``sare data scramble`` writes); a
folder of such folders scores every instance, with predictions in matching sub-folders of
``--pred``. Each object is scored on its fixed evaluation points (``--points`` area-weighted
surface samples, :func:`sare.data.preprocess.evaluation_points`, point-cloud pieces drawn from
their points) with :func:`sare.eval.metrics.score_object`, the function the evaluator uses, so
the two agree exactly on the same poses. A prediction may sit in a different global frame than
the ground truth: it is aligned through the anchor (the fragment of largest surface area, a point
cloud's estimated from its density) before scoring, in the files' own units.

``--json`` prints one JSON object per instance. JSON has no NaN or infinity: a non-finite number
is printed as ``null`` and named, with its value, in a ``"non_finite"`` field (e.g.
``{"TE": null, ..., "non_finite": {"TE": "inf"}}``).
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sare.cli import argtypes
from sare.data.poses import check_names, read_poses
from sare.errors import SareError
from sare.eval.foreign import (
    FORMATS,
    detect_format,
    garf_files_by_instance,
    read_prediction,
    read_rpf_results,
)
from sare.eval.metrics import METRICS, PROTOCOLS, aggregate, json_safe, score_object
from sare.eval.tables import DISPLAY

GT_FILE = "gt_poses.json"
PRED_FILE = "poses.json"


@dataclass
class Piece:
    name: str
    points: np.ndarray  # (n, 3) evaluation points, own frame
    area: float  # surface area (estimated for point clouds)


def load_pieces(folder: Path, names: list[str], total_points: int, seed: int) -> list[Piece]:
    """The pieces' evaluation points (``total_points`` per object, split by area) and areas."""
    from sare.data.mesh_io import load_fragment
    from sare.data.preprocess import evaluation_points, fragment_area

    missing = [n for n in names if not (folder / n).is_file()]
    if missing:
        raise SareError(f"{folder}: piece files listed in {GT_FILE} not found: {', '.join(missing)}")
    frags = [load_fragment(folder / n, name=n) for n in names]
    areas = np.array([fragment_area(f) for f in frags])
    points = evaluation_points(frags, areas, total_points, seed)
    return [Piece(f.name, p, float(a)) for f, p, a in zip(frags, points, areas, strict=True)]


def anchor_index(pieces: list[Piece]) -> int:
    """The largest surface area (meshes and point clouds alike)."""
    return int(np.argmax([p.area for p in pieces]))


def score_instance(
    folder: Path, pred_file: Path, gt_file: Path, protocol: str, total_points: int, seed: int, fmt: str = "poses"
) -> dict[str, Any]:
    gt = read_poses(gt_file)
    pred = read_prediction(pred_file, fmt, gt)
    names = list(gt)
    check_names(pred, names, str(pred_file))
    pieces = load_pieces(folder, names, total_points, seed)
    a = anchor_index(pieces)
    gt_arr = np.stack([gt[n] for n in names])
    pred_arr = np.stack([pred[n] for n in names])
    result = score_object([p.points for p in pieces], pred_arr, gt_arr, protocol=protocol, anchor=a)
    return {"name": folder.name, **result, "anchor": names[a], "parts": names}


def _instances(fragments: Path, pred: Path, gt: Path | None, fmt: str = "poses") -> list[tuple[Path, Path, Path]]:
    """(piece folder, predicted poses, GT poses) for one instance or every sub-folder instance."""
    if not fragments.is_dir():
        raise SareError(f"--fragments {fragments} is not a folder")
    if gt is not None and not gt.exists():
        raise SareError(f"--gt: not found: {gt}")
    if gt is None:
        gt_file = fragments / GT_FILE
    else:
        gt_file = gt if gt.is_file() else gt / GT_FILE
    if gt_file.is_file():
        pred_file = pred / PRED_FILE if pred.is_dir() else pred
        if not pred_file.is_file():
            raise SareError(f"--pred: poses file not found: {pred_file}")
        return [(fragments, pred_file, gt_file)]
    gt_root = fragments if gt is None else gt
    subs = sorted(d for d in fragments.iterdir() if d.is_dir() and (gt_root / d.name / GT_FILE).is_file())
    if not subs:
        raise SareError(
            f"--fragments {fragments}: no {GT_FILE} in it or in its sub-folders (write one with `sare data scramble`)"
        )
    if not pred.is_dir():
        raise SareError(
            f"--pred {pred} must be a folder with one sub-folder per instance when scoring a folder"
        )
    if fmt == "garf":
        files = garf_files_by_instance(pred, [d.name for d in subs])
        missing = [d.name for d in subs if d.name not in files]
        if missing:
            raise SareError(f"--pred {pred}: no GARF result whose 'name' is instance {', '.join(missing)}")
        return [(d, files[d.name], gt_root / d.name / GT_FILE) for d in subs]
    missing = [d.name for d in subs if not (pred / d.name / PRED_FILE).is_file()]
    if missing:
        raise SareError(f"--pred {pred}: no {PRED_FILE} for instances {', '.join(missing)}")
    return [(d, pred / d.name / PRED_FILE, gt_root / d.name / GT_FILE) for d in subs]


def _print_table(rows: list[dict[str, Any]], protocol: str) -> None:
    from rich.console import Console
    from rich.table import Table

    metrics = METRICS[protocol]
    table = Table(title=f"sare score — protocol: {protocol}")
    for col in ("instance", "K", "anchor"):
        table.add_column(col, no_wrap=True)
    for m in metrics:
        table.add_column(DISPLAY[m][0], justify="right")
    for r in rows:
        table.add_row(r["name"], str(r["K"]), r["anchor"], *(f"{r[m] * DISPLAY[m][1]:.2f}" for m in metrics))
    if len(rows) > 1:
        table.add_section()
        for label, g in aggregate(rows)["groups"].items():
            table.add_row(
                f"mean {label}", f"n={g['n']}", "", *(f"{g[m] * DISPLAY[m][1]:.2f}" for m in metrics)
            )
    Console().print(table)


def run(args: argparse.Namespace) -> int:
    if args.points < 1:
        raise SareError(f"--points must be positive, got {args.points}")
    fmt = detect_format(Path(args.pred)) if args.format == "auto" else args.format
    if fmt == "rpf":  # RPF's files hold its own metrics, not poses: aggregated as they are
        if args.protocol != "rpf":
            raise SareError("--format rpf: RPF's per-sample files hold RPF-protocol metrics only; add --protocol rpf")
        rows = [{**r, "anchor": "-"} for r in read_rpf_results(Path(args.pred))]
        instances = []
    elif not args.fragments:
        raise SareError(f"--fragments is required to score {fmt} predictions (the pieces and their gt_poses.json)")
    else:
        instances = _instances(Path(args.fragments), Path(args.pred), Path(args.gt) if args.gt else None, fmt)
        rows = []
    for row in rows if args.json else []:
        print(json.dumps(json_safe(row)), flush=True)
    for folder, pred_file, gt_file in instances:
        rows.append(score_instance(folder, pred_file, gt_file, args.protocol, args.points, args.seed, fmt))
        if args.json:
            print(json.dumps(json_safe(rows[-1])), flush=True)
    if not args.json:
        _print_table(rows, args.protocol)
    return 0


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "score",
        help="score predicted fragment poses against ground truth",
        description="Score predicted fragment poses (GARF or RPF protocol) after aligning them to the GT "
        "through the anchor fragment (largest surface area).",
    )
    p.add_argument(
        "--fragments", default=None, help="instance folder (pieces + gt_poses.json) or a folder of them"
    )
    p.add_argument("--pred", required=True, help="predicted poses.json, or a folder of <instance>/poses.json "
                   "(GARF: a json_results file or folder; RPF: a results/ file or folder)")
    p.add_argument("--format", choices=("auto", *FORMATS), default="auto",
                   help="prediction format (default: detected from the file's keys; see sare.eval.foreign)")
    p.add_argument("--gt", default=None, help=f"GT poses (default: <fragments>/{GT_FILE}, per instance)")
    p.add_argument("--protocol", choices=PROTOCOLS, default="garf", help="metric protocol (default: garf)")
    p.add_argument("--points", type=int, default=5000, help="surface samples per object (default 5000)")
    p.add_argument("--seed", type=argtypes.seed, default=0, help="sampling seed (default 0)")
    p.add_argument("--json", action="store_true", help="print one JSON object per instance")
    p.set_defaults(func=run)
