"""Assembly metrics for one object and their aggregation by fragment-count bucket (tables of them:
:mod:`sare.eval.tables`).

Two protocols (DESIGN §6); every result dict carries ``"protocol"`` so numbers are never mixed up.
Both are the *anchor-fixed* variant: the anchor's pose is given, and a prediction in another global
frame is first aligned through the anchor (a no-op for SARe, which clamps the anchor).

Every object is scored on one fixed point set: about 5000 area-weighted surface samples
(:func:`sare.data.preprocess.evaluation_points`, GARF's count), independent of the model's query
count M, its allocator and its encoder; the evaluator and ``sare score`` both call
:func:`score_object` on those points, so they agree exactly on the same poses.

``"garf"`` (the paper's, following GARF / Breaking Bad; the anchor is counted in every average):

- ``PA``: fraction of parts with ``chamfer(pred_i, gt_i) < pa_threshold`` (no matching between parts).
- ``CD``: GARF's ``shape_cd``: per evaluation point ``d = nn²(pred → GT assembly) + nn²(GT →
  pred assembly)``, averaged per part, then over parts.
- ``RMSE_R`` / ``RMSE_T``: on GARF's poses, which map each fragment's *input frame* (its GT
  points centred at their centroid and turned by a random rotation ``R_i``, drawn per object)
  to the assembled frame: GT pose ``(R_iᵀ, c_i)``, predicted pose ``(ΔR_i R_iᵀ, Δ_i c_i)`` with
  ``Δ_i = T_pred,i T_gt,i⁻¹``. RMSE(R): per part, RMS over the three XYZ Euler angles (degrees) of
  the wrap-around difference ``min(|e1-e2|, 360-|e1-e2|)``; RMSE(T): per part
  ``sqrt(mean_xyz (t_pred - t_gt)²)`` (the centroid's displacement); both averaged over parts.
  Neither depends on the fragments' file frames.

``"rpf"`` (Rectified Point Flow, anchor-fixed):

- ``PA``: Hungarian matching of GT to predicted parts on the binary cost ``cd >= pa_threshold``;
  matched pairs with ``cd < pa_threshold`` over all parts (interchangeable parts count as correct).
- ``CD``: RPF's object Chamfer of the pooled assemblies.
- ``RE`` (degrees, geodesic) and ``TE`` (``||t||``) of RPF's residual ``Δ = T_pred T_gt⁻¹`` (about
  the assembled-frame origin), predicted poses re-indexed by the matching, summed over non-anchor
  parts and divided by *all* parts. This is a variant, not RPF's computation: RPF scores its flow's
  raw (non-rigid) samples and refines each part with ICP before RE/TE; here the input points are
  moved by the fitted rigid poses and no ICP runs, so the numbers are not comparable to RPF's
  tables in general (:data:`VARIANT` names the variant in every table and JSON).

Lengths are measured in the object's normalised frame: every point and translation is divided by
``scale``, the longest side of the GT assembly's axis-aligned bounding box (of the evaluation
points), so the PA threshold means the same for pieces given in metres or millimetres. Breaking Bad
and sare's generator already normalise each object into the unit box (longest side 1), where the
scale is the sampled points' extent, just under 1. Tables report CD ×10⁻³ and RMSE(T)/TE ×10⁻²,
as the papers do.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment

from sare.eval.intervals import bootstrap_ci, object_of
from sare.geometry.chamfer import chamfer, nearest_sq
from sare.geometry.rotations import euler_wrap_diff_deg, euler_xyz_deg, geodesic_deg, random_rotation

PROTOCOLS = ("garf", "rpf")
METRICS: dict[str, tuple[str, ...]] = {
    "garf": ("PA", "CD", "RMSE_R", "RMSE_T"),
    "rpf": ("PA", "CD", "RE", "TE"),
}
#: how each protocol's numbers are measured, printed above every table
VARIANT: dict[str, str] = {
    "garf": "GARF, anchor-fixed; PA and CD on fixed area-weighted surface samples; RMSE(R) (XYZ Euler) "
    "and RMSE(T) (centroid) of the poses from GARF's centred, randomly rotated input frames; lengths in "
    "the object's normalised frame (longest side of the GT assembly's bounding box = 1)",
    "rpf": "RPF-style, anchor-fixed (GT anchor pose given); the input points moved by the rigid poses, "
    "not RPF's raw flow samples; PA with Hungarian matching; RE/TE of T_pred T_gt^-1 about the "
    "assembled-frame origin without RPF's per-part ICP; lengths in the object's normalised frame",
}


#: PA's threshold on a fragment's Chamfer distance (squared distances, in the data's units)
PA_THRESHOLD = 0.01


def legend(protocol: str) -> str:
    """The paragraph under every results table (``metrics.md``, a sweep's ``results.md``): what PA counts."""
    matching = "parts matched to each other by the Hungarian method first" if protocol == "rpf" else "no matching between parts"
    return (f"PA: the share of an object's fragments placed correctly, averaged over objects. A fragment is correct when the Chamfer "
            f"distance (mean squared nearest-neighbour distance, both ways, in the object's normalised frame: lengths over the longest side of the true assembly's bounding box) between its predicted and its true "
            f"placement, on the object's fixed evaluation points, is below {PA_THRESHOLD:g} ({matching}). The anchor fragment is given at "
            f"its true pose and counts toward PA, as in GARF and Breaking Bad, so an object of K fragments scores at least 1/K; "
            f"'PA if left in place' is the PA of leaving every fragment where it arrived.")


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


def garf_input_rotations(k: int, seed: int = 0) -> np.ndarray:
    """(K, 3, 3) random rotations of GARF's input frames, one stream per ``seed``."""
    return random_rotation(np.random.default_rng(np.random.SeedSequence([seed, 4243])), n=k)


def object_seed(assembled: Sequence[np.ndarray]) -> int:
    """A seed drawn from the object itself, so each object gets its own GARF input rotations (as
    GARF draws them per sample) rather than fragment i turning the same way in every object: crc32
    of the parts' point counts and their GT-assembled centroids in the normalised frame, rounded
    to 0.01, so any unit, file frame or re-sampling of the same points draws the same rotations."""
    key = [(len(p), *(np.round(p.mean(0), 2) + 0.0).tolist()) for p in assembled]  # + 0.0: no -0.0
    return zlib.crc32(repr(key).encode())


def normalising_scale(points: Sequence[np.ndarray], gt: np.ndarray) -> float:
    """The longest side of the GT assembly's bounding box: the unit of the normalised frame."""
    pooled = np.concatenate([transform(T, p) for T, p in zip(gt, points, strict=True)])
    side = float((pooled.max(0) - pooled.min(0)).max())
    if not side > 0:
        raise ValueError("the GT assembly has zero extent: the points coincide")
    return side


def garf_poses(
    points: Sequence[np.ndarray], pred: np.ndarray, gt: np.ndarray, input_rotations: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """GARF's (rotations, translations) of the predicted and GT poses from each fragment's
    centred, rotated input frame: ``(R_pred (K,3,3), t_pred (K,3), R_gt, t_gt)`` (module docstring)."""
    centroids = np.stack([transform(T, p).mean(0) for T, p in zip(gt, points, strict=True)])
    delta = pred @ np.linalg.inv(gt)
    r_gt = np.transpose(input_rotations, (0, 2, 1))
    r_pred = delta[:, :3, :3] @ r_gt
    t_pred = np.einsum("kij,kj->ki", delta[:, :3, :3], centroids) + delta[:, :3, 3]
    return r_pred, t_pred, r_gt, centroids


def score_object(
    points: Sequence[np.ndarray],
    pred: np.ndarray | Sequence[np.ndarray],
    gt: np.ndarray | Sequence[np.ndarray],
    protocol: str = "garf",
    pa_threshold: float = PA_THRESHOLD,
    anchor: int | None = None,
    input_rotations: np.ndarray | None = None,
    normalise: bool = True,
) -> dict[str, Any]:
    """Score one object.

    ``points[i]``: fragment i's evaluation points in its own frame (dataset units); ``pred[i]``,
    ``gt[i]``: 4x4 poses mapping that frame into the assembled frame, in any unit: lengths are
    divided by :func:`normalising_scale` first (``normalise=False`` keeps the files' units). ``anchor`` (default: the
    fragment with the most points, i.e. the largest area for area-weighted points) fixes the
    global frame: the prediction is aligned to the GT through it; the RPF error sums exclude it,
    the GARF protocol counts every part. ``input_rotations`` (K, 3, 3): the rotations of GARF's
    input frames (default :func:`garf_input_rotations` seeded by :func:`object_seed`).

    Returns ``protocol``, ``K``, ``anchor``, ``scale`` (the unit lengths were divided by), the
    protocol's metrics (see module docstring), and per part ``part_cd`` and ``part_correct`` (for
    ``rpf``: of the part matched to GT part i), and for ``garf`` ``part_rmse_r`` (degrees; ``RMSE_R``
    is their mean).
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
    scale = normalising_scale(pts, gt) if normalise else 1.0
    if scale != 1.0:
        unit = np.diag([1 / scale] * 3 + [1.0])
        pts = [p / scale for p in pts]
        pred, gt = unit @ pred @ np.linalg.inv(unit), unit @ gt @ np.linalg.inv(unit)
    pred = gt[anchor] @ np.linalg.inv(pred[anchor]) @ pred  # anchor-fixed: align through the anchor
    pred_pts = [transform(T, p) for T, p in zip(pred, pts, strict=True)]
    gt_pts = [transform(T, p) for T, p in zip(gt, pts, strict=True)]
    out: dict[str, Any] = {"protocol": protocol, "K": k, "anchor": anchor, "scale": scale}
    pooled_pred, pooled_gt = np.concatenate(pred_pts), np.concatenate(gt_pts)
    if protocol == "garf":
        d = nearest_sq(pooled_pred, pooled_gt) + nearest_sq(pooled_gt, pooled_pred)
        ends = np.cumsum([len(p) for p in pts])
        out["CD"] = float(np.mean([seg.mean() for seg in np.split(d, ends[:-1])]))
        part_cd = np.array([chamfer(p, g) for p, g in zip(pred_pts, gt_pts, strict=True)])
        correct = part_cd < pa_threshold
        rots = garf_input_rotations(k, object_seed(gt_pts)) if input_rotations is None else np.asarray(input_rotations, dtype=np.float64)
        r_pred, t_pred, r_gt, t_gt = garf_poses(pts, pred, gt, rots)
        dr = euler_wrap_diff_deg(euler_xyz_deg(r_pred), euler_xyz_deg(r_gt))
        dt = t_pred - t_gt
        out["PA"] = float(correct.mean())
        part_rmse_r = np.sqrt((dr**2).mean(axis=1))
        out["RMSE_R"] = float(part_rmse_r.mean())
        out["part_rmse_r"] = part_rmse_r.tolist()
        out["RMSE_T"] = float(np.sqrt((dt**2).mean(axis=1)).mean())
    else:
        out["CD"] = chamfer(pooled_pred, pooled_gt)
        cost = np.array([[chamfer(g, p) for p in pred_pts] for g in gt_pts])  # (gt, pred)
        rows, cols = linear_sum_assignment(cost >= pa_threshold)
        match = np.empty(k, dtype=np.int64)
        match[rows] = cols
        part_cd = cost[np.arange(k), match]
        correct = part_cd < pa_threshold
        others = np.arange(k) != anchor
        residual = pred[match] @ np.linalg.inv(gt)
        re = geodesic_deg(residual[:, :3, :3], np.eye(3))
        te = np.linalg.norm(residual[:, :3, 3], axis=1)
        out["PA"] = float(correct.mean())
        out["RE"] = float(re[others].sum() / k)
        out["TE"] = float(te[others].sum() / k)
        out["match"] = match.tolist()
    out["part_cd"] = part_cd.tolist()
    out["part_correct"] = correct.tolist()
    return out


def object_groups(rows: Sequence[Mapping[str, Any]]) -> list[str] | None:
    """The object of each named row (:func:`sare.eval.intervals.object_of`), for a cluster
    bootstrap over objects; None when a row has no name."""
    if not rows or any("name" not in r for r in rows):
        return None
    return [object_of(str(r["name"])) for r in rows]


def bucket_label(lo: int, hi: int) -> str:
    return f"K {lo}-{hi}"


def aggregate(
    rows: Iterable[Mapping[str, Any]], buckets: Sequence[tuple[int, int]] = ((2, 20), (21, 50))
) -> dict[str, Any]:
    """Mean of every metric over objects, per K bucket (inclusive bounds) and overall.

    Rows are :func:`score_object` dicts (plus an optional ``subset``). When any row has a subset,
    groups ``"<subset> K lo-hi"`` and ``"<subset> all"`` come first. Returns ``{"protocol",
    "metrics", "groups": {label: {"n": count, metric: mean, "PA_lo", "PA_hi"}}}`` (the PA's
    bootstrap 95 % interval, resampling whole objects when rows are named fractures:
    :func:`object_groups`); empty groups are left out.
    """
    rows = list(rows)
    protocols = {r["protocol"] for r in rows}
    if len(protocols) != 1:
        raise ValueError(f"aggregate needs rows of exactly one protocol, got {sorted(protocols) or 'none'}")
    protocol = protocols.pop()
    metrics = METRICS[protocol]

    def mean_of(members: list[Mapping[str, Any]]) -> dict[str, Any]:
        lo, hi = bootstrap_ci([r["PA"] for r in members], groups=object_groups(members))
        return {"n": len(members), **{m: float(np.mean([r[m] for r in members])) for m in metrics}, "PA_lo": lo, "PA_hi": hi}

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


# -- structure heads ----------------------------------------------------------------------------

def auroc(scores: np.ndarray, labels: np.ndarray) -> float:
    """Area under the ROC curve (Mann–Whitney U with average ranks for ties); nan without both classes."""
    from scipy.stats import rankdata

    scores, labels = np.asarray(scores, dtype=np.float64), np.asarray(labels) > 0.5
    pos, neg = int(labels.sum()), int((~labels).sum())
    if pos == 0 or neg == 0:
        return math.nan
    ranks = rankdata(scores)
    return float((ranks[labels].sum() - pos * (pos + 1) / 2) / (pos * neg))


def average_precision(scores: np.ndarray, labels: np.ndarray) -> float:
    """Average precision ``Σ_k (R_k - R_{k-1}) P_k`` over the distinct score thresholds (as
    scikit-learn's ``average_precision_score``); nan without positives."""
    scores, labels = np.asarray(scores, dtype=np.float64), np.asarray(labels) > 0.5
    if not labels.any():
        return math.nan
    order = np.argsort(-scores, kind="stable")
    s, y = scores[order], labels[order]
    last = np.r_[np.flatnonzero(np.diff(s)), len(s) - 1]  # end of each block of tied scores
    tp = np.cumsum(y)[last]
    precision = tp / (last + 1)
    recall = tp / y.sum()
    return float(np.sum(np.diff(np.r_[0.0, recall]) * precision))


def f1_score(scores: np.ndarray, labels: np.ndarray, threshold: float = 0.5) -> float:
    """F1 of ``scores >= threshold`` against ``labels``; nan when both are all negative."""
    pred, labels = np.asarray(scores) >= threshold, np.asarray(labels) > 0.5
    tp = int((pred & labels).sum())
    denom = int(pred.sum() + labels.sum())
    return math.nan if denom == 0 else 2 * tp / denom


def structure_record(
    K: int, frac_prob: np.ndarray | None, frac_label: np.ndarray, contact_prob: np.ndarray | None, contact_label: np.ndarray
) -> dict[str, Any]:
    """One object's head outputs (None: the model has no such head) and labels: per-query
    fracture, and the K(K-1)/2 fragment pairs (upper triangle; the diagonal is not a pair)."""
    iu = np.triu_indices(K, 1)
    return {"K": K,
            "frac_prob": None if frac_prob is None else np.asarray(frac_prob, dtype=np.float64), "frac_label": np.asarray(frac_label),
            "contact_prob": None if contact_prob is None else np.asarray(contact_prob, dtype=np.float64)[:K, :K][iu],
            "contact_label": np.asarray(contact_label)[:K, :K][iu]}


def structure_metrics(
    records: Sequence[Mapping[str, Any]], buckets: Sequence[tuple[int, int]] = ((2, 20), (21, 50))
) -> dict[str, dict[str, Any]]:
    """Fracture head AUROC and F1@0.5, contact head AP and F1@0.5 per K bucket and overall, pooled
    over the queries / fragment pairs of the group's objects (:func:`structure_record` each).
    Records without a head's output (``None``) are left out of that head's numbers."""

    def pooled(members: list[Mapping[str, Any]], key: str) -> tuple[np.ndarray, np.ndarray]:
        have = [r for r in members if r.get(f"{key}_prob") is not None]
        if not have:
            return np.zeros(0), np.zeros(0)
        return np.concatenate([r[f"{key}_prob"] for r in have]), np.concatenate([r[f"{key}_label"] for r in have])

    def of(members: list[Mapping[str, Any]]) -> dict[str, Any]:
        fp, fl = pooled(members, "frac")
        cp, cl = pooled(members, "contact")
        nan = math.nan
        return {"n": len(members),
                "fracture_AUROC": auroc(fp, fl) if len(fp) else nan, "fracture_F1": f1_score(fp, fl) if len(fp) else nan,
                "contact_AP": average_precision(cp, cl) if len(cp) else nan, "contact_F1": f1_score(cp, cl) if len(cp) else nan}

    out: dict[str, dict[str, Any]] = {}
    for lo, hi in buckets:
        inside = [r for r in records if lo <= r["K"] <= hi]
        if inside:
            out[bucket_label(lo, hi)] = of(inside)
    out["all"] = of(list(records))
    return out


# -- JSON ---------------------------------------------------------------------------------------


def json_safe(row: Mapping[str, Any]) -> dict[str, Any]:
    """``row`` with every non-finite number (NaN, ±inf, JSON has none) replaced by ``null``, and a
    ``"non_finite"`` field naming each such key and its value (e.g. ``{"TE": "inf"}``); nested
    lists and dicts are cleaned the same way, their keys joined with dots."""
    reasons: dict[str, str] = {}

    def clean(value: Any, key: str) -> Any:
        if isinstance(value, float) and not math.isfinite(value):
            reasons[key] = str(value)
            return None
        if isinstance(value, Mapping):
            return {k: clean(v, f"{key}.{k}" if key else str(k)) for k, v in value.items()}
        if isinstance(value, (list, tuple)):
            return [clean(v, f"{key}.{i}") for i, v in enumerate(value)]
        if isinstance(value, np.generic):
            return clean(value.item(), key)
        return value

    out = clean(dict(row), "")
    if reasons:
        out["non_finite"] = reasons
    return out
