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
from functools import partial

import numpy as np
from scipy.spatial import cKDTree

from sare_registrars.assembly import moved
from sare_registrars.pairwise import (
    FAR,
    MAX_PATCHES,
    MIN_PATCH_POINTS,
    Hypothesis,
    Judge,
    PairSettings,
    PreparedFragment,
    contact,
    continuity,
    inside,
    register_pair,
)


@dataclass
class Placement:
    """Why fragment ``fragment`` was placed (or not): the placed fragment it mates most with, and
    the evidence of the mating (its ``transform``: the pose in the assembled frame; its
    ``coverage``: the share of the fragment's fracture area mated with the assembly)."""

    fragment: int
    parent: int
    hypothesis: Hypothesis

    @property
    def pose(self) -> np.ndarray:
        return self.hypothesis.transform


def sample_area(frag: PreparedFragment) -> np.ndarray:
    """(n,) area per sample: a disc holding the 6 nearest samples, split among them."""
    ring, _ = frag.tree.query(frag.points, k=min(7, len(frag.points)))
    return np.pi * ring[:, -1] ** 2 / max(1, ring.shape[1] - 1)


def composite(frags: list[PreparedFragment], poses: dict[int, np.ndarray], exposed: dict[int, np.ndarray]) -> tuple[PreparedFragment, np.ndarray, np.ndarray]:
    """The placed fragments as one fragment in the assembled frame whose fracture samples are the
    exposed ones (its crease patches cut to what is exposed); the owner of every sample and its
    index in the owner."""
    order = sorted(poses)
    placed = [moved(poses[o], frags[o]) for o in order]
    points, normals = np.concatenate([m[0] for m in placed]), np.concatenate([m[1] for m in placed])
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


def mated(target: PreparedFragment, frag: PreparedFragment, transform: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The fracture samples of ``target`` and of ``frag`` (at ``transform``, its frame -> the
    assembly's) that touch the other's, and the distances of ``frag``'s to ``target``'s."""
    rot, t = transform[:3, :3], transform[:3, 3]
    fr_j, fr_i = np.flatnonzero(frag.fracture), np.flatnonzero(target.fracture)
    touch_j, dist_j = contact(frag.points[fr_j] @ rot.T + t, frag.normals[fr_j] @ rot.T, target, tol)
    touch_i, _ = contact((target.points[fr_i] - t) @ rot, target.normals[fr_i] @ rot, frag, tol)
    return fr_i[touch_i], fr_j[touch_j], dist_j[touch_j]


def judge(target: PreparedFragment, frag: PreparedFragment, target_area: np.ndarray, frag_area: np.ndarray, tol: float, pen_weight: float,
          p: np.ndarray, q: np.ndarray, transform: np.ndarray) -> Hypothesis:
    """Evidence for ``frag`` at ``transform`` (its frame -> the assembly's) against the assembly
    ``target``: the mated area (the smaller of the two sides), as a share of ``frag``'s fracture
    area, times the continuity of the outer surfaces, less interpenetration. The whole fragments
    are judged, whichever patches ``p``, ``q`` proposed the pose."""
    rot, t = transform[:3, :3], transform[:3, 3]
    pj, nj = frag.points @ rot.T + t, frag.normals @ rot.T
    mated_i, mated_j, dist = mated(target, frag, transform, tol)
    total = float(frag_area[frag.fracture].sum())
    share = min(float(frag_area[mated_j].sum()), float(target_area[mated_i].sum())) / total if total > 0 else 0.0
    rmse = float(np.sqrt(np.mean(dist**2))) if len(dist) else float("inf")
    pi = (target.points[target.probe] - t) @ rot
    penetration = max(float(inside(pj[frag.probe], target, tol).mean()), float(inside(pi, frag, tol).sum()) / len(frag.probe))
    outer_j = frag.probe[~frag.fracture[frag.probe]]
    agree, near = continuity(pj[outer_j], nj[outer_j], target, 2 * tol)
    smooth = (agree + 1) / (near + 2)
    fit = len(mated_j) / max(1, int(frag.fracture.sum()))
    return Hypothesis(transform, fit, rmse, penetration, share, share * smooth - pen_weight * penetration)


def greedy_assembly(
    frags: list[PreparedFragment], contact_prob: np.ndarray, roots: list[int], cfg: PairSettings, rng: np.random.Generator,
    contact_threshold: float, min_share: float, max_penetration: float, clear_margin: float,
) -> tuple[dict[int, np.ndarray], list[Placement]]:
    """World poses of the fragments the greedy assembly could place (the roots at identity), and
    the placement evidence of every free fragment it tried (the last attempt for unplaced ones).

    Each round places the candidate whose score, scaled down when a clearly different pose scored
    nearly as well (margin below ``clear_margin``), is highest: ambiguous fragments wait until
    more of their neighbours are placed."""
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
            score: Judge = partial(judge, target, frags[f], target_area, areas[f], tol, cfg.penetration_weight)
            if last is not None and f in attempts and contact_prob[f, last] < contact_threshold:
                # not expected to touch the newcomer: its previous pose, judged again on what is exposed now
                margin = attempts[f].hypothesis.margin
                hyp = score(np.zeros(0, int), np.zeros(0, int), attempts[f].pose)
                hyp.margin = margin
            else:
                hyp = register_pair(target, frags[f], cfg, rng, judge=score)
            if hyp is None:
                continue
            mated_t, mated_f, _ = mated(target, frags[f], hyp.transform, tol)
            parents = owner[mated_t]
            parent = int(np.bincount(parents).argmax()) if len(parents) else sorted(poses)[0]
            attempts[f] = Placement(f, parent, hyp)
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
    placed = {p.fragment for p in placements}
    return poses, placements + [a for f, a in sorted(attempts.items()) if f not in placed]

