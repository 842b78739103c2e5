"""Readers for other methods' prediction files, so ``sare score`` scores them under one protocol.

**GARF** (``ai4ce/GARF``, ``assembly/models/denoiser/denoiser_base.py::test_step``) writes one
``json_results/<index>.json`` per object. Fields read:

- ``pred_trans_rots``: the prediction after every denoising step, ``(steps, K, 7)``; the last step
  is the prediction (a single ``(K, 7)`` list is accepted too). Each row is ``[tx, ty, tz, qw, qx,
  qy, qz]``: a scalar-first unit quaternion and a translation mapping the part's canonical points
  (centred, randomly rotated by GARF's loader) into the assembled frame, ``p = R(q) p_c + t``.
- ``gt_trans_rots``: the same ``(K, 7)`` for the ground truth. A part's predicted pose in its file
  frame is therefore ``M_pred M_gt⁻¹`` (what GARF's own ``view_assembly.glb`` applies), followed by
  the file's ground-truth pose when the pieces are not stored assembled (``sare data scramble``).
- ``mesh_scale``: GARF divides meshes by ``max(1, largest part extent)``; translations are in those
  units and are multiplied back (default 1).
- ``pieces``: comma-separated part names in row order (``removal_pieces``, comma-separated, are
  left out of the rows; rows past the named parts are GARF's redundant parts and are ignored). A
  name matches a fragment file by exact name or by stem (``piece_0`` matches ``piece_0.obj``).
- ``name``: the object key (``everyday/Bottle/<hash>/fractured_0``); used to match files to
  instance folders (by the key, its last component, or the key with ``/`` replaced by ``_``).

GARF's quaternions pass through fp16 in ``test_step``; they are renormalised here.

**RPF** (``GradientSpaces/Rectified-Point-Flow``, ``eval/evaluator.py::_save_single_result``, with
``model.save_results=true``) writes ``results/<dataset>_sample<index>_generation<g>.json`` holding
metrics only, no poses: ``name``, ``dataset``, ``num_parts``, ``generation_idx``, ``scales``,
``part_accuracy``, ``object_chamfer``, ``rotation_error`` (°), ``translation_error`` (original
units) and recalls. These cannot be re-scored; :func:`read_rpf_results` turns them into result rows
of the ``rpf`` protocol (mean over generations, as RPF's ``avg/`` logs), so they are aggregated,
bucketed and given intervals exactly like ``sare score`` rows.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sare.data.poses import PoseFileError, check_rigid, read_json, read_poses

FORMATS = ("poses", "garf", "rpf")
RPF_METRICS = {"PA": "part_accuracy", "CD": "object_chamfer", "RE": "rotation_error", "TE": "translation_error"}


def _load_json(path: Path) -> dict[str, Any]:
    data = read_json(path, "prediction file")
    if not isinstance(data, dict):
        raise PoseFileError(f"{path}: expected a JSON object")
    return data


def trans_quat_matrix(row: Sequence[float]) -> np.ndarray:
    """4x4 of a GARF row ``[tx, ty, tz, qw, qx, qy, qz]`` (quaternion renormalised)."""
    from scipy.spatial.transform import Rotation

    row = np.asarray(row, dtype=np.float64)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(row[3:7] / np.linalg.norm(row[3:7]), scalar_first=True).as_matrix()
    T[:3, 3] = row[:3]
    return T


def _match(piece: str, names: Sequence[str]) -> str | None:
    for n in names:
        if n == piece or Path(n).stem == piece:
            return n
    return None


def read_garf(path: str | Path, gt: Mapping[str, np.ndarray] | None = None) -> dict[str, np.ndarray]:
    """Poses (fragment file frame -> assembled frame, file units) of a GARF ``json_results`` file.

    ``gt``: the instance's ground-truth poses (``gt_poses.json``), whose names the result uses;
    without it the pieces are taken to be stored assembled (Breaking Bad) and keep GARF's names.
    """
    path = Path(path)
    data = _load_json(path)
    missing = [k for k in ("pieces", "pred_trans_rots", "gt_trans_rots") if k not in data]
    if missing:
        raise PoseFileError(f"{path}: not a GARF json_results file (missing {', '.join(missing)})")
    removed = {p for p in str(data.get("removal_pieces") or "").split(",") if p}
    pieces = [p for p in str(data["pieces"]).split(",") if p and p not in removed]
    try:
        pred = np.asarray(data["pred_trans_rots"], dtype=np.float64)
        gt_rows = np.asarray(data["gt_trans_rots"], dtype=np.float64)
    except (TypeError, ValueError):
        raise PoseFileError(f"{path}: pred_trans_rots / gt_trans_rots must be numeric arrays") from None
    pred = pred[-1] if pred.ndim == 3 else pred
    if pred.ndim != 2 or pred.shape[1] != 7 or gt_rows.shape != pred.shape:
        raise PoseFileError(f"{path}: expected (steps, K, 7) pred_trans_rots and (K, 7) gt_trans_rots, got {list(np.shape(data['pred_trans_rots']))} and {list(gt_rows.shape)}")
    if len(pred) < len(pieces):
        raise PoseFileError(f"{path}: {len(pieces)} pieces named but only {len(pred)} poses")
    scale = float(data.get("mesh_scale", 1.0))
    names = list(gt) if gt is not None else pieces
    poses: dict[str, np.ndarray] = {}
    for k, piece in enumerate(pieces):
        name = _match(piece, names)
        if name is None:
            raise PoseFileError(f"{path}: piece '{piece}' matches no fragment (have {', '.join(names)})")
        rel = trans_quat_matrix(pred[k]) @ np.linalg.inv(trans_quat_matrix(gt_rows[k]))
        rel[:3, 3] *= scale
        poses[name] = check_rigid(rel @ (gt[name] if gt is not None else np.eye(4)), f"{path}: piece '{piece}'")
    return poses


def garf_object_name(path: str | Path) -> str:
    """The ``name`` (object key) of a GARF ``json_results`` file."""
    return str(_load_json(Path(path)).get("name", ""))


def garf_files_by_instance(pred_dir: Path, instances: Sequence[str]) -> dict[str, Path]:
    """Map instance folder names to the GARF result files in ``pred_dir`` whose ``name`` is the
    instance (the full key, its last component, or the key with ``/`` replaced by ``_``)."""
    found: dict[str, Path] = {}
    for f in sorted(pred_dir.glob("*.json")):
        key = garf_object_name(f)
        for candidate in (key, key.rsplit("/", 1)[-1], key.replace("/", "_")):
            if candidate in instances:
                found.setdefault(candidate, f)
                break
    return found


def read_prediction(path: Path, fmt: str, gt: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Predicted poses of one instance from a ``poses.json`` (``fmt="poses"``) or a GARF file."""
    if fmt == "garf":
        return read_garf(path, gt)
    if fmt == "poses":
        return read_poses(path)
    raise PoseFileError(f"--format {fmt}: poses can be read from {', '.join(FORMATS[:2])} files only")


def detect_format(path: Path) -> str:
    """``garf``, ``rpf`` or ``poses`` from a file's keys (a folder: its first ``.json``)."""
    files = [path] if path.is_file() else sorted(path.glob("*.json"))[:1] + sorted(path.glob("*/poses.json"))[:1]
    for f in files:
        try:
            keys = set(json.loads(f.read_text(encoding="utf-8")))
        except (OSError, ValueError, TypeError):
            continue
        if {"pred_trans_rots", "gt_trans_rots"} <= keys:
            return "garf"
        if "part_accuracy" in keys and "num_parts" in keys:
            return "rpf"
    return "poses"


def read_rpf_results(path: str | Path) -> list[dict[str, Any]]:
    """Result rows (``name``, ``K``, ``PA``, ``CD``, ``RE``, ``TE``, ``generations``) of RPF's per-sample
    files: one ``.json`` or a ``results/`` folder of them; generations of one sample are averaged."""
    path = Path(path)
    files = [path] if path.is_file() else sorted(path.glob("*.json"))
    if not files:
        raise PoseFileError(f"--pred {path}: no RPF result files (results/<dataset>_sample<i>_generation<g>.json)")
    by_sample: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for f in files:
        data = _load_json(f)
        missing = [k for k in ("name", "num_parts", *RPF_METRICS.values()) if k not in data]
        if missing:
            raise PoseFileError(f"{f}: not an RPF result file (missing {', '.join(missing)}; run RPF's test with model.save_results=true)")
        by_sample.setdefault((str(data.get("dataset", "")), str(data["name"])), []).append(data)
    rows = []
    for (_, name), gens in by_sample.items():
        row: dict[str, Any] = {"name": name, "K": int(gens[0]["num_parts"]), "protocol": "rpf", "generations": len(gens)}
        row.update({m: float(np.mean([float(g[key]) for g in gens])) for m, key in RPF_METRICS.items()})
        rows.append(row)
    return rows
