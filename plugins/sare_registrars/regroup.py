"""Regrouping: move groups of placed fragments as one rigid body against the rest of the assembly.

A search that places fragments one at a time can settle a subassembly in a wrong but
self-consistent pose: a plate's pieces flipped together, a wine glass's pieces turned together
about its axis. Each placement mated well when it was made, and moving one fragment alone
breaks its mating with the others, so no single-fragment move repairs it; moving the anchor
against all the rest does. Here each free fragment alone, and all free fragments together, is
registered as one body against the rest (:func:`sare_registrars.pairwise.register_pair` on the two
composites, each offering the fracture samples it does not mate inside itself), and the move is
kept when the whole assembly then mates clearly more of its fracture area (the value the
searches compare; a right assembly mates nearly all of it) without the group interpenetrating.
"""

from __future__ import annotations

from dataclasses import replace
from functools import partial

import numpy as np

from sare_registrars.assembly import joint_refine, placement_evidence, touching
from sare_registrars.greedy import composite, judge, mated_share
from sare_registrars.pairwise import PairSettings, PreparedFragment, register_pair

#: share of a fragment's fracture samples that must touch another for the two to be joined
JOINED = 0.05
#: a move's registration tries at most this many uniform rotations and refines this many patch
#: pairs (measured 2026-12-21, on the 36 held-out fractures with every group moved: 87.55 % against the
#: search's 1000 and 4 at 86.16 %, in about the same time)
MOVE_ROTATIONS = 300
MOVE_PATCH_PAIRS = 2


def regroup(
    frags: list[PreparedFragment], areas: list[np.ndarray], poses: dict[int, np.ndarray], roots: list[int], cfg: PairSettings,
    rng: np.random.Generator, tol: float, max_penetration: float, gain: float, passes: int,
) -> dict[int, np.ndarray]:
    """``poses`` with group moves that raise the assembly's mated share (:func:`mated_share`) by
    more than ``gain``, tried group by group (:func:`_groups`), for up to ``passes`` passes (a pass
    without a kept move ends it). Roots never move; ``areas``: per-sample areas of each fragment."""
    value = mated_share(frags, areas, poses, tol)
    cfg = replace(cfg, region_rotations=min(cfg.region_rotations or cfg.random_rotations, MOVE_ROTATIONS),
                  patch_pairs=min(cfg.patch_pairs, MOVE_PATCH_PAIRS))
    for _ in range(passes):
        moved_any = False
        for group in _groups(frags, poses, roots, tol):
            rest = {f: p for f, p in poses.items() if f not in group}
            trial = _moved(frags, areas, poses, rest, group, cfg, rng, tol, max_penetration)
            if trial is None:
                continue
            trial = joint_refine(frags, trial, roots, tol, 1)
            v = mated_share(frags, areas, trial, tol)
            if v > value + gain and all(placement_evidence(frags, trial, f, tol)[1] <= max_penetration for f in group):
                poses, value, moved_any = trial, v, True
        if not moved_any:
            break
    return poses


def _moved(
    frags: list[PreparedFragment], areas: list[np.ndarray], poses: dict[int, np.ndarray], rest: dict[int, np.ndarray], group: set[int],
    cfg: PairSettings, rng: np.random.Generator, tol: float, max_penetration: float,
) -> dict[int, np.ndarray] | None:
    """``poses`` with ``group`` registered as one body against ``rest`` (None: no admissible pose)."""
    moving = {f: poses[f] for f in group}
    target, _, _ = composite(frags, rest, _exposed(frags, rest, tol))
    source, _, _ = composite(frags, moving, _exposed(frags, moving, tol))
    target_area = np.concatenate([areas[f] for f in sorted(rest)])
    source_area = np.concatenate([areas[f] for f in sorted(moving)])
    score = partial(judge, target, source, target_area, source_area, tol, cfg.penetration_weight)
    hyp = register_pair(target, source, cfg, rng, judge=score)
    if hyp is None or hyp.penetration > max_penetration:
        return None
    return {**poses, **{f: hyp.transform @ poses[f] for f in group}}


def _exposed(frags: list[PreparedFragment], poses: dict[int, np.ndarray], tol: float) -> dict[int, np.ndarray]:
    """Per fragment of ``poses``, its fracture samples that touch none of the others there: what
    this side offers the other (the surfaces mated inside a side are no part of the seam)."""
    out = {}
    for f in poses:
        region = np.flatnonzero(frags[f].fracture)
        out[f] = frags[f].fracture.copy()
        out[f][region[touching(frags, poses, f, region, tol)]] = False
    return out


def _groups(frags: list[PreparedFragment], poses: dict[int, np.ndarray], roots: list[int], tol: float) -> list[set[int]]:
    """The groups moved against the rest: each free fragment alone, and, with a lone root, all
    free fragments together (the root against the rest), each kept when the rest is connected
    over the fragments that touch at ``poses``. A lone fragment against a lone root is left out
    (that is the pairwise registration the search already made). Splits with several fragments
    on both sides are not tried: on the 36 held-out fractures every kept move had one side alone,
    and they would double the moves at K = 5."""
    placed = sorted(poses)
    if len(placed) <= 2:
        return []
    free = [f for f in placed if f not in roots]
    joined: dict[int, set[int]] = {f: set() for f in placed}
    for f in placed:
        region = np.flatnonzero(frags[f].fracture)
        for o in placed:
            if o != f and len(region) and touching(frags, {f: poses[f], o: poses[o]}, f, region, tol).mean() > JOINED:
                joined[f].add(o)
                joined[o].add(f)
    candidates = [{f} for f in free] + ([set(free)] if len(roots) == 1 and len(free) > 1 else [])
    return [g for g in candidates if _connected(set(placed) - g, joined) and _connected(g, joined)]


def _connected(nodes: set[int], joined: dict[int, set[int]]) -> bool:
    """Whether ``nodes`` (non-empty) form one connected piece over ``joined``."""
    if not nodes:
        return False
    seen, stack = set(), [min(nodes)]
    while stack:
        x = stack.pop()
        if x not in seen:
            seen.add(x)
            stack.extend(joined[x] & nodes)
    return seen == nodes
