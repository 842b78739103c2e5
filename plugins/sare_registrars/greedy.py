"""Greedy assembly: fragments join the growing assembly one at a time, each registered against the
fracture surface the assembly still leaves exposed.

Pairwise registration must know which part of a fragment's fracture region mates with which
neighbour. Here the assembly decides instead: a fragment's candidate poses are registered against
the union of the placed fragments' unmated fracture samples, every candidate fragment is judged
by the area it mates (both sides) without interpenetration, the best one is placed, and the
samples it mated on both sides are consumed, so no facet is used twice.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from sare_registrars.pairwise import (
    FAR,
    MAX_PATCHES,
    MIN_PATCH_POINTS,
    Hypothesis,
    PairSettings,
    PreparedFragment,
    contact,
    continuity,
    inside,
    register_pair,
)


@dataclass
class Placement:
    """Why fragment ``fragment`` was placed (or not): its pose in the assembled frame, the placed
    fragment it mates most with, and the evidence of the mating."""

    fragment: int
    parent: int
    pose: np.ndarray
    hypothesis: Hypothesis  # its coverage: the share of the fragment's fracture area mated with the assembly


def sample_area(frag: PreparedFragment) -> np.ndarray:
    """(n,) area per sample: a disc holding the 6 nearest samples, split among them."""
    ring, _ = frag.tree.query(frag.points, k=min(7, len(frag.points)))
    return np.pi * ring[:, -1] ** 2 / max(1, ring.shape[1] - 1)


def _moved(frag: PreparedFragment, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return frag.points @ pose[:3, :3].T + pose[:3, 3], frag.normals @ pose[:3, :3].T


def composite(frags: list[PreparedFragment], poses: dict[int, np.ndarray], exposed: dict[int, np.ndarray]) -> tuple[PreparedFragment, np.ndarray, np.ndarray]:
    """The placed fragments as one fragment in the assembled frame whose fracture samples are the
    exposed ones (its crease patches cut to what is exposed); the owner of every sample and its
    index in the owner."""
    order = sorted(poses)
    moved = [_moved(frags[o], poses[o]) for o in order]
    points, normals = np.concatenate([m[0] for m in moved]), np.concatenate([m[1] for m in moved])
    owner = np.concatenate([np.full(len(frags[o].points), o) for o in order])
    local = np.concatenate([np.arange(len(frags[o].points)) for o in order])
    starts = np.cumsum([0] + [len(frags[o].points) for o in order])
    fracture = np.concatenate([exposed[o] for o in order])
    patches = []
    for o, start in zip(order, starts):
        for p in frags[o].patches:
            kept = p[exposed[o][p]]
            if len(kept) >= MIN_PATCH_POINTS:
                patches.append(kept + start)
    patches = sorted(patches, key=len, reverse=True)[:MAX_PATCHES]
    region, rest = np.flatnonzero(fracture), np.flatnonzero(~fracture)
    tree = cKDTree(points)
    probe = np.concatenate([frags[o].probe + start for o, start in zip(order, starts)])
    dipoles = np.concatenate([frags[o].dipoles + start for o, start in zip(order, starts)])
    area = np.concatenate([frags[o].dipole_area for o in order])
    joined = PreparedFragment(points, normals, fracture, tree, cKDTree(points[region] if len(region) else np.full((1, 3), FAR)),
                              cKDTree(points[rest] if len(rest) else np.full((1, 3), FAR)), max(frags[o].spacing for o in order),
                              patches, probe, dipoles, area)
    return joined, owner, local


def judge(target: PreparedFragment, frag: PreparedFragment, target_area: np.ndarray, frag_area: np.ndarray, transform: np.ndarray,
          tol: float, pen_weight: float) -> tuple[Hypothesis, np.ndarray, np.ndarray]:
    """Evidence for ``frag`` at ``transform`` (its frame -> the assembly's) against the assembly
    ``target``: the mated area (the smaller of the two sides), as a share of ``frag``'s fracture
    area, times the continuity of the outer surfaces, less interpenetration. Also returns the
    mated samples on each side (indices into ``target`` and ``frag``)."""
    rot, t = transform[:3, :3], transform[:3, 3]
    pj, nj = frag.points @ rot.T + t, frag.normals @ rot.T
    pi, ni = (target.points - t) @ rot, target.normals @ rot
    fr_j, fr_i = np.flatnonzero(frag.fracture), np.flatnonzero(target.fracture)
    touch_j, dist_j = contact(pj[fr_j], nj[fr_j], target, tol)
    touch_i, _ = contact(pi[fr_i], ni[fr_i], frag, tol)
    total = float(frag_area[fr_j].sum())
    mated = min(float(frag_area[fr_j][touch_j].sum()), float(target_area[fr_i][touch_i].sum()))
    share = mated / total if total > 0 else 0.0
    rmse = float(np.sqrt(np.mean(dist_j[touch_j] ** 2))) if touch_j.any() else float("inf")
    penetration = max(float(inside(pj[frag.probe], target, tol).mean()), float(inside(pi[target.probe], frag, tol).sum()) / len(frag.probe))
    outer_j = frag.probe[~frag.fracture[frag.probe]]
    agree, near = continuity(pj[outer_j], nj[outer_j], target, 2 * tol)
    smooth = (agree + 1) / (near + 2)
    fit = float(touch_j.mean()) if len(touch_j) else 0.0
    hyp = Hypothesis(transform, fit, rmse, penetration, share, share * smooth - pen_weight * penetration)
    return hyp, fr_i[touch_i], fr_j[touch_j]


def greedy_assembly(
    frags: list[PreparedFragment], contact_prob: np.ndarray, roots: list[int], cfg: PairSettings, rng: np.random.Generator,
    contact_threshold: float, min_share: float, max_penetration: float, clear_margin: float, revisits: int = 0,
) -> tuple[dict[int, np.ndarray], list[Placement]]:
    """World poses of the fragments the greedy assembly could place (the roots at identity), and
    the placement evidence of every free fragment it tried (the last attempt for unplaced ones).

    Each round places the candidate whose score, scaled down when a clearly different pose scored
    nearly as well (margin below ``clear_margin``), is highest: ambiguous fragments wait until
    more of their neighbours are placed. Then, ``revisits`` times, every placed fragment is
    registered again against all the others (:func:`_revisit`)."""
    k = len(frags)
    poses = {r: np.eye(4) for r in roots}
    exposed = {i: frags[i].fracture.copy() for i in range(k)}
    areas = [sample_area(f) for f in frags]
    tol = cfg.tolerance * max(f.spacing for f in frags)
    attempts: dict[int, Placement] = {}
    placements: list[Placement] = []
    last: int | None = None  # the fragment placed in the previous round
    while True:
        free = [f for f in range(k) if f not in poses and max(contact_prob[f, o] for o in poses) >= contact_threshold]
        if not free:
            break
        target, owner, local = composite(frags, poses, exposed)
        if not target.fracture.any():
            break
        target_area = np.concatenate([areas[o] for o in sorted(poses)])
        best: tuple[float, Placement, np.ndarray, np.ndarray] | None = None
        for f in free:  # a free fragment has nothing consumed: its whole fracture region is exposed

            def score(p: np.ndarray, q: np.ndarray, transform: np.ndarray, f: int = f) -> Hypothesis:
                return judge(target, frags[f], target_area, areas[f], transform, tol, cfg.penetration_weight)[0]

            if last is not None and f in attempts and contact_prob[f, last] < contact_threshold:
                # not expected to touch the newcomer: its previous pose, judged again on what is exposed now
                margin = attempts[f].hypothesis.margin
                hyp = score(np.zeros(0, int), np.zeros(0, int), attempts[f].pose)
                hyp.margin = margin
            else:
                hyp = register_pair(target, frags[f], cfg, rng, judge=score)
            if hyp is None:
                continue
            _, mated_t, mated_f = judge(target, frags[f], target_area, areas[f], hyp.transform, tol, cfg.penetration_weight)
            parents = owner[mated_t]
            parent = int(np.bincount(parents).argmax()) if len(parents) else sorted(poses)[0]
            attempts[f] = Placement(f, parent, hyp.transform, hyp)
            ok = hyp.penetration <= max_penetration and hyp.coverage >= min_share
            rank = hyp.score * min(1.0, max(0.0, hyp.margin) / clear_margin)
            if ok and (best is None or rank > best[0]):
                best = (rank, attempts[f], mated_t, mated_f)
        if best is None:
            break
        _, placement, mated_t, mated_f = best
        poses[placement.fragment] = placement.pose
        placements.append(placement)
        last = placement.fragment
        exposed[placement.fragment][mated_f] = False
        for o in np.unique(owner[mated_t]):
            exposed[int(o)][local[mated_t[owner[mated_t] == o]]] = False
    for _ in range(revisits):
        for placement in placements:
            _revisit(frags, poses, placement, areas, cfg, rng, tol)
    placed = {p.fragment for p in placements}
    return poses, placements + [a for f, a in sorted(attempts.items()) if f not in placed]


def exposed_at(frags: list[PreparedFragment], poses: dict[int, np.ndarray], tol: float) -> dict[int, np.ndarray]:
    """Per placed fragment, its fracture samples that no other placed fragment's fracture samples touch."""
    out = {}
    for f in poses:
        points, normals = _moved(frags[f], poses[f])
        free = frags[f].fracture.copy()
        for o in poses:
            if o != f:
                inv = np.linalg.inv(poses[o])
                hit, _ = contact(points @ inv[:3, :3].T + inv[:3, 3], normals @ inv[:3, :3].T, frags[o], tol)
                free &= ~hit
        out[f] = free
    return out


def _revisit(frags: list[PreparedFragment], poses: dict[int, np.ndarray], placement: Placement, areas: list[np.ndarray],
             cfg: PairSettings, rng: np.random.Generator, tol: float) -> None:
    """Register a placed fragment again against all the others, now that its later neighbours are
    placed too; keep the new pose when it scores higher there (an early, ambiguous placement is
    corrected by the context that came after it)."""
    f = placement.fragment
    others = {o: pose for o, pose in poses.items() if o != f}
    target, owner, _ = composite(frags, others, exposed_at(frags, others, tol))
    if not target.fracture.any():
        return
    target_area = np.concatenate([areas[o] for o in sorted(others)])

    def score(p: np.ndarray, q: np.ndarray, transform: np.ndarray) -> Hypothesis:
        return judge(target, frags[f], target_area, areas[f], transform, tol, cfg.penetration_weight)[0]

    current = score(np.zeros(0, int), np.zeros(0, int), poses[f])
    hyp = register_pair(target, frags[f], cfg, rng, judge=score)
    if hyp is not None and hyp.score > current.score:
        _, mated_t, _ = judge(target, frags[f], target_area, areas[f], hyp.transform, tol, cfg.penetration_weight)
        if len(mated_t):
            placement.parent = int(np.bincount(owner[mated_t]).argmax())
        poses[f] = placement.pose = hyp.transform
        placement.hypothesis = hyp
