"""Assembly metrics for one object, their aggregation by fragment-count bucket, and result tables.

Two protocols (DESIGN §6); every result dict carries ``"protocol"`` so numbers are never mixed up.

``"garf"`` (the paper's, following GARF / Breaking Bad; the anchor is counted in every average):

- ``PA``: fraction of parts with ``chamfer(pred_i, gt_i) < pa_threshold`` (no matching between parts).
- ``CD``: Chamfer between the whole predicted and the whole GT assembly (all points pooled).
  GARF's code instead averages per-point distances per part and then over parts; with
  area-proportional sampling the two differ only in how parts are weighted.
- ``RMSE_R``: per part, RMS over the three XYZ Euler angles (degrees) of the wrap-around difference
  ``min(|e1-e2|, 360-|e1-e2|)``; mean over parts.
- ``RMSE_T``: per part ``sqrt(mean_xyz dt^2)``; mean over parts.

``"rpf"`` (Rectified Point Flow):

- ``PA``: Hungarian matching of GT to predicted parts on the binary cost ``cd >= pa_threshold``;
  matched pairs with ``cd < pa_threshold`` over all parts (interchangeable parts count as correct).
- ``CD``: as above.
- ``RE`` (degrees, geodesic) and ``TE`` (``||dt||``): predicted poses re-indexed by the matching,
  summed over non-anchor parts and divided by *all* parts. RPF additionally refines each part with
  ICP before measuring RE/TE (to absorb part symmetry); that step is skipped here, so RE/TE are
  upper bounds of RPF's values for symmetric parts. RE equals the angle of RPF's residual
  ``T_gt T_pred^-1``; TE here is the displacement of the fragment's own-frame origin, whereas
  RPF's residual translation is taken about the assembled-frame origin (equal when RE = 0).

Units are those of the input points and translations (Breaking Bad: object ≈ unit box). Tables
report CD ×10⁻³ and RMSE(T)/TE ×10⁻², as the papers do.
"""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment

from sare.geometry.chamfer import chamfer
from sare.geometry.rotations import euler_wrap_diff_deg, euler_xyz_deg, geodesic_deg

PROTOCOLS = ("garf", "rpf")
METRICS: dict[str, tuple[str, ...]] = {
    "garf": ("PA", "CD", "RMSE_R", "RMSE_T"),
    "rpf": ("PA", "CD", "RE", "TE"),
}
#: (column title, multiplier) of each metric in printed tables
DISPLAY: dict[str, tuple[str, float]] = {
    "PA": ("PA (%)", 100.0),
    "CD": ("CD (×10⁻³)", 1e3),
    "RMSE_R": ("RMSE(R) (°)", 1.0),
    "RMSE_T": ("RMSE(T) (×10⁻²)", 1e2),
    "RE": ("RE (°)", 1.0),
    "TE": ("TE (×10⁻²)", 1e2),
}


def transform(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4x4 rigid transform to (n, 3) points: ``R p + t``."""
    return points @ T[:3, :3].T + T[:3, 3]


def _check_inputs(points: Sequence[np.ndarray], pred: np.ndarray, gt: np.ndarray) -> None:
    k = len(points)
    if k == 0:
        raise ValueError("score_object needs at least one fragment")
    if pred.shape != (k, 4, 4) or gt.shape != (k, 4, 4):
        raise ValueError(f"expected poses of shape ({k}, 4, 4), got pred {pred.shape} and gt {gt.shape}")
    for i, p in enumerate(points):
        if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
            raise ValueError(f"fragment {i}: points must be a non-empty (n, 3) array, got {p.shape}")


def score_object(
    points: Sequence[np.ndarray],
    pred: np.ndarray | Sequence[np.ndarray],
    gt: np.ndarray | Sequence[np.ndarray],
    protocol: str = "garf",
    pa_threshold: float = 0.01,
    anchor: int | None = None,
) -> dict[str, Any]:
    """Score one object.

    ``points[i]``: fragment i's points in its own frame (dataset units); ``pred[i]``, ``gt[i]``:
    4x4 poses mapping that frame into the assembled frame. ``anchor`` (default: the fragment with
    the most points, i.e. the largest area under area-proportional sampling) is excluded from the
    RPF error sums; the GARF protocol counts every part and only reports it.

    Returns ``protocol``, ``K``, ``anchor``, the protocol's metrics (see module docstring), and per
    part ``part_cd`` and ``part_correct`` (for ``rpf``: of the part matched to GT part i).
    """
    if protocol not in PROTOCOLS:
        raise ValueError(f"unknown protocol '{protocol}'; choose one of {', '.join(PROTOCOLS)}")
    pts = [np.asarray(p, dtype=np.float64) for p in points]
    pred = np.asarray(pred, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    _check_inputs(pts, pred, gt)
    k = len(pts)
    if anchor is None:
        anchor = int(np.argmax([len(p) for p in pts]))
    pred_pts = [transform(T, p) for T, p in zip(pred, pts, strict=True)]
    gt_pts = [transform(T, p) for T, p in zip(gt, pts, strict=True)]
    out: dict[str, Any] = {"protocol": protocol, "K": k, "anchor": anchor}
    out["CD"] = chamfer(np.concatenate(pred_pts), np.concatenate(gt_pts))
    if protocol == "garf":
        part_cd = np.array([chamfer(p, g) for p, g in zip(pred_pts, gt_pts, strict=True)])
        correct = part_cd < pa_threshold
        dr = euler_wrap_diff_deg(euler_xyz_deg(pred[:, :3, :3]), euler_xyz_deg(gt[:, :3, :3]))
        dt = pred[:, :3, 3] - gt[:, :3, 3]
        out["PA"] = float(correct.mean())
        out["RMSE_R"] = float(np.sqrt((dr**2).mean(axis=1)).mean())
        out["RMSE_T"] = float(np.sqrt((dt**2).mean(axis=1)).mean())
    else:
        cost = np.array([[chamfer(g, p) for p in pred_pts] for g in gt_pts])  # (gt, pred)
        rows, cols = linear_sum_assignment(cost >= pa_threshold)
        match = np.empty(k, dtype=np.int64)
        match[rows] = cols
        part_cd = cost[np.arange(k), match]
        correct = part_cd < pa_threshold
        others = np.arange(k) != anchor
        re = geodesic_deg(pred[match, :3, :3], gt[:, :3, :3])
        te = np.linalg.norm(pred[match, :3, 3] - gt[:, :3, 3], axis=1)
        out["PA"] = float(correct.mean())
        out["RE"] = float(re[others].sum() / k)
        out["TE"] = float(te[others].sum() / k)
        out["match"] = match.tolist()
    out["part_cd"] = part_cd.tolist()
    out["part_correct"] = correct.tolist()
    return out


def bucket_label(lo: int, hi: int) -> str:
    return f"K {lo}-{hi}"


def aggregate(
    rows: Iterable[Mapping[str, Any]], buckets: Sequence[tuple[int, int]] = ((2, 20), (21, 50))
) -> dict[str, Any]:
    """Mean of every metric over objects, per K bucket (inclusive bounds) and overall.

    Rows are :func:`score_object` dicts (plus an optional ``subset``). When any row has a subset,
    groups ``"<subset> K lo-hi"`` and ``"<subset> all"`` come first. Returns ``{"protocol",
    "metrics", "groups": {label: {"n": count, metric: mean}}}``; empty groups are left out.
    """
    rows = list(rows)
    protocols = {r["protocol"] for r in rows}
    if len(protocols) != 1:
        raise ValueError(f"aggregate needs rows of exactly one protocol, got {sorted(protocols) or 'none'}")
    protocol = protocols.pop()
    metrics = METRICS[protocol]

    def mean_of(members: list[Mapping[str, Any]]) -> dict[str, Any]:
        return {"n": len(members), **{m: float(np.mean([r[m] for r in members])) for m in metrics}}

    def split(members: list[Mapping[str, Any]], prefix: str) -> dict[str, dict[str, Any]]:
        out = {}
        for lo, hi in buckets:
            inside = [r for r in members if lo <= r["K"] <= hi]
            if inside:
                out[prefix + bucket_label(lo, hi)] = mean_of(inside)
        out[prefix + "all"] = mean_of(members)
        return out

    groups: dict[str, dict[str, Any]] = {}
    subsets = sorted({r["subset"] for r in rows if r.get("subset")})
    for s in subsets:
        groups.update(split([r for r in rows if r.get("subset") == s], f"{s} "))
    groups.update(split(rows, ""))
    return {"protocol": protocol, "metrics": list(metrics), "groups": groups}


def _fmt(value: float, scale: float) -> str:
    return "nan" if math.isnan(value) else f"{value * scale:.2f}"


def markdown_table(agg: Mapping[str, Any]) -> str:
    """The aggregate as a Markdown table in the papers' display units, titled with its protocol."""
    metrics = agg["metrics"]
    head = ["group", "n", *(DISPLAY[m][0] for m in metrics)]
    lines = [
        f"Protocol: {agg['protocol']}",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "|".join(["---"] + ["---:"] * (len(head) - 1)) + "|",
    ]
    for label, g in agg["groups"].items():
        cells = [label, str(g["n"]), *(_fmt(g[m], DISPLAY[m][1]) for m in metrics)]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_csv(agg: Mapping[str, Any], path: str | os.PathLike) -> None:
    """Write the aggregate as CSV in raw units (columns: protocol, group, n, metrics...)."""
    metrics = agg["metrics"]
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(["protocol", "group", "n", *metrics])
        for label, g in agg["groups"].items():
            w.writerow([agg["protocol"], label, g["n"], *(repr(g[m]) for m in metrics)])
