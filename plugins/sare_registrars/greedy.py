"""``assembly: greedy``: fragments join the growing assembly one at a time, each registered against the
fracture surface the assembly still leaves exposed.

Pairwise registration must know which part of a fragment's fracture region mates with which
neighbour. Here the assembly decides instead: a fragment's candidate poses are registered against
the union of the placed fragments' unmated fracture samples, every candidate fragment is judged
by the area it mates (both sides) without interpenetration, the best one is placed, and the
samples it mated on both sides are consumed, so no facet is used twice. An assembly that mates
little of its fracture surface is grown again from other fragments (:func:`restarted_assembly`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from functools import partial
from typing import Annotated

import numpy as np
from scipy.spatial import cKDTree

from sare.interfaces import Assembly, PairEvidence
from sare.value_ranges import Bounds
from sare_registrars.assembly import Context, moved, touching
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
    same_pose,
)


class Greedy(Assembly):
    """``min_mated_share``: the smallest share of a fragment's fracture area that must mate for it
    to be placed; ``clear_margin``: a candidate whose score leads a clearly different pose by less
    than this waits (its rank is scaled down); ``beam``: partial assemblies kept per round (1: plain
    greedy); ``starts`` (lone anchor only): while the assembly mates less than ``enough`` of all
    fracture area, it is grown again from up to ``starts`` - 1 other fragments and the one that
    mates most is kept (1: the anchor only); ``incremental``: from the second round on, a candidate
    is searched against the fragment placed last only (its exposed fracture samples) and judged
    on the whole assembly beside its previous pose, so a round costs one small registration per
    candidate instead of one against the growing assembly (false: against the whole assembly)."""

    def __init__(
        self,
        min_mated_share: Annotated[float, Bounds(ge=0, le=1)] = 0.05,
        clear_margin: Annotated[float, Bounds(gt=0)] = 0.1,
        beam: Annotated[int, Bounds(ge=1)] = 1,
        starts: Annotated[int, Bounds(ge=1)] = 5,
        enough: Annotated[float, Bounds(ge=0, le=1)] = 0.8,
        incremental: bool = False,
    ):
        self.min_mated_share, self.clear_margin, self.beam, self.starts, self.enough = min_mated_share, clear_margin, beam, starts, enough
        self.incremental = incremental

    def assemble(self, fragments: Sequence[PreparedFragment], contact_prob: np.ndarray, roots: Sequence[int], context: Context,
                 rng: np.random.Generator) -> tuple[dict[int, np.ndarray], dict[int, PairEvidence], list[PairEvidence]]:
        """Poses from :func:`greedy_assembly` (or :func:`restarted_assembly`); each free
        fragment's evidence as an edge from the placed fragment it mates most with."""
        frags, roots = list(fragments), list(roots)
        settings = (context.pair, rng, context.contact_threshold, self.min_mated_share, context.max_penetration, self.clear_margin, self.beam)
        if len(roots) == 1 and self.starts > 1:
            poses, placements, _ = restarted_assembly(frags, contact_prob, roots[0], *settings, self.starts, self.enough, seeds=context.seeds,
                                                      incremental=self.incremental)
        else:
            poses, placements, _ = greedy_assembly(frags, contact_prob, roots, *settings, seeds=context.seeds, incremental=self.incremental)
        via, edges = {}, []
        for p in placements:
            h, kept = p.hypothesis, p.fragment in poses
            reason = "registered" if kept else "penetrates" if h.penetration > context.max_penetration else "low coverage"
            relative = np.linalg.inv(poses[p.parent]) @ p.pose if kept else None
            edge = PairEvidence(p.parent, p.fragment, kept, reason, h.fit, h.rmse, h.penetration, h.coverage,
                                float(contact_prob[p.parent, p.fragment]), h.score, h.margin, relative, h.seeded)
            edges.append(edge)
            if kept:
                via[p.fragment] = edge
        tried = {p.fragment for p in placements}
        for f in range(len(frags)):
            if f not in poses and f not in tried:  # never in predicted contact with the assembly
                partner = max(poses, key=lambda o: contact_prob[f, o])
                edges.append(PairEvidence(partner, f, False, "no predicted contact", contact_prob=float(contact_prob[f, partner])))
        return poses, via, edges


#: ``seeds(fragment, frame)``: starting poses of a fragment in another's frame (:meth:`Context.seeds`)
Seeds = Callable[..., list[np.ndarray]]


def no_seeds(fragment: int, frame: int) -> list[np.ndarray]:
    return []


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
    """(n,) area per sample (:attr:`PreparedFragment.area`, computed once per fragment)."""
    return frag.area


def mated_share(frags: list[PreparedFragment], areas: list[np.ndarray], poses: dict[int, np.ndarray], tol: float) -> float:
    """The share of all fragments' fracture area (``areas``: per sample) that touches another
    placed fragment's fracture samples at ``poses``: near 1 for a right assembly, while a wrong
    placement strands its own and its neighbours' surfaces."""
    total = sum(float(a[f.fracture].sum()) for a, f in zip(areas, frags))
    mated_area = 0.0
    for f in poses:
        region = np.flatnonzero(frags[f].fracture)
        mated_area += float(areas[f][region[touching(frags, poses, f, region, tol)]].sum())
    return mated_area / total if total > 0 else 0.0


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
    ends = np.cumsum([0] + [len(frags[o].dipoles) for o in order])
    members = [(slice(int(a), int(b)), (m[0].min(0), m[0].max(0))) for a, b, m in zip(ends[:-1], ends[1:], placed)]
    joined = PreparedFragment(points, normals, fracture, tree, cKDTree(points[region] if len(region) else np.full((1, 3), FAR)),
                              cKDTree(points[rest] if len(rest) else np.full((1, 3), FAR)), max(frags[o].spacing for o in order),
                              patches, probe, dipoles, area, members=members)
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


@dataclass
class _State:
    """A partial assembly: placed poses, the fracture samples still exposed, the placements in
    order, every free fragment's last attempt, and the share of all fracture area mated so far."""

    poses: dict[int, np.ndarray]
    exposed: dict[int, np.ndarray]
    placements: list[Placement]
    attempts: dict[int, Placement]
    value: float = 0.0

    @property
    def last(self) -> int | None:
        """The fragment placed in the previous round."""
        return self.placements[-1].fragment if self.placements else None


#: (rank, placement, mated samples of the composite, mated samples of the fragment, mated area of both)
_Candidate = tuple[float, Placement, np.ndarray, np.ndarray, float]


def greedy_assembly(
    frags: list[PreparedFragment], contact_prob: np.ndarray, roots: list[int], cfg: PairSettings, rng: np.random.Generator,
    contact_threshold: float, min_share: float, max_penetration: float, clear_margin: float, beam: int = 1, seeds: Seeds = no_seeds,
    incremental: bool = False,
) -> tuple[dict[int, np.ndarray], list[Placement], float]:
    """World poses of the fragments the greedy assembly could place (the roots at identity), the
    placement evidence of every free fragment it tried (the last attempt for unplaced ones), and
    the share of all fracture area the assembly mates.

    Each round places the candidate whose score, scaled down when a clearly different pose scored
    nearly as well (margin below ``clear_margin``), is highest: ambiguous fragments wait until
    more of their neighbours are placed. With ``beam`` > 1 the ``beam`` best placements of every
    kept partial assembly are each tried, the ``beam`` partial assemblies that mate the largest
    share of all fracture area are kept, and the finished one that mates most wins: the fracture
    surfaces of a right assembly all mate, while an early wrong placement leaves the later
    fragments less to mate with. ``seeds(f, root)``: starting poses of fragment f in the frame
    of ``roots[0]`` (the flow's), registered beside the search's own. ``incremental``: see
    :class:`Greedy`."""
    areas = [sample_area(f) for f in frags]
    fracture_area = sum(float(a[f.fracture].sum()) for a, f in zip(areas, frags))
    tol = cfg.tolerance * max(f.spacing for f in frags)
    live = [_State({r: np.eye(4) for r in roots}, {i: f.fracture.copy() for i, f in enumerate(frags)}, [], {})]
    done: list[_State] = []
    while live:
        children = []
        for state in live:
            found = _candidates(state, frags, areas, contact_prob, cfg, rng, tol, contact_threshold, min_share, max_penetration, clear_margin,
                                partial(seeds, frame=roots[0]), incremental)
            if found is None:
                done.append(state)
                continue
            candidates, owner, local = found
            children.extend(_place(state, c, owner, local, fracture_area) for c in candidates[:beam])
        live = _distinct(sorted(children, key=lambda s: -s.value), tol)[:beam]
    final = max(done, key=lambda s: s.value)
    placed = {p.fragment for p in final.placements}
    return final.poses, final.placements + [a for f, a in sorted(final.attempts.items()) if f not in placed], final.value


def restarted_assembly(
    frags: list[PreparedFragment], contact_prob: np.ndarray, anchor: int, cfg: PairSettings, rng: np.random.Generator,
    contact_threshold: float, min_share: float, max_penetration: float, clear_margin: float, beam: int, starts: int, enough: float,
    seeds: Seeds = no_seeds, incremental: bool = False,
) -> tuple[dict[int, np.ndarray], list[Placement], float]:
    """:func:`greedy_assembly` grown from the anchor and, while the best assembly so far mates less
    than ``enough`` of all fracture area, from up to ``starts`` - 1 other fragments (largest
    fracture area first), each expressed in the anchor's frame; the assembly that mates most
    wins. A right assembly mates nearly all its fracture surface, while a wrong early placement
    strands the rest; another start grows in another order and avoids that placement."""
    settings = (contact_threshold, min_share, max_penetration, clear_margin, beam)
    best = greedy_assembly(frags, contact_prob, [anchor], cfg, rng, *settings, seeds=seeds, incremental=incremental)
    area = [float(sample_area(f)[f.fracture].sum()) for f in frags]
    others = sorted((f for f in range(len(frags)) if f != anchor), key=lambda f: -area[f])[: starts - 1]
    streams = rng.integers(0, 2**63 - 1, size=len(others))  # each start its own stream: the same run however many came before
    for start, stream in zip(others, streams):
        if best[2] >= enough:
            break
        poses, placements, value = greedy_assembly(frags, contact_prob, [start], cfg, np.random.default_rng(stream), *settings, seeds=seeds,
                                                   incremental=incremental)
        if anchor not in poses or value <= best[2]:
            continue
        frame = np.linalg.inv(poses[anchor])
        # every pose into the anchor's frame; the start hangs off the anchor, with the evidence of
        # the placement that joined the anchor to it
        placements = [Placement(start, anchor, replace(p.hypothesis, transform=frame)) if p.fragment == anchor
                      else replace(p, hypothesis=replace(p.hypothesis, transform=frame @ p.pose)) for p in placements]
        poses = {f: frame @ p for f, p in poses.items()}
        best = (poses, placements, value)
    return best


def _candidates(
    state: _State, frags: list[PreparedFragment], areas: list[np.ndarray], contact_prob: np.ndarray, cfg: PairSettings, rng: np.random.Generator,
    tol: float, contact_threshold: float, min_share: float, max_penetration: float, clear_margin: float,
    seeds: Callable[[int], list[np.ndarray]], incremental: bool = False,
) -> tuple[list[_Candidate], np.ndarray, np.ndarray] | None:
    """The placeable candidates of one round, best rank first, with the composite's sample owners
    and their indices in the owners (None when nothing can be placed). Records every attempt."""
    poses = state.poses
    free = [f for f in range(len(frags)) if f not in poses and max(contact_prob[f, o] for o in poses) >= contact_threshold]
    if not free:
        return None
    target, owner, local = composite(frags, poses, state.exposed)
    if not target.fracture.any():
        return None
    target_area = np.concatenate([areas[o] for o in sorted(poses)])
    newcomer = None  # the fragment placed last, alone, for the incremental search
    if incremental and state.last is not None and state.exposed[state.last].any():
        newcomer, _, _ = composite(frags, {state.last: poses[state.last]}, state.exposed)
    out: list[_Candidate] = []
    for f in free:  # a free fragment has nothing consumed: its whole fracture region is exposed
        score: Judge = partial(judge, target, frags[f], target_area, areas[f], tol, cfg.penetration_weight)
        previous = state.attempts.get(f)
        if previous is not None and (newcomer is not None or (state.last is not None and contact_prob[f, state.last] < contact_threshold)):
            # its previous pose, judged again on what is exposed now
            hyp = score(np.zeros(0, int), np.zeros(0, int), previous.pose)
            hyp.margin = previous.hypothesis.margin
            if newcomer is not None and contact_prob[f, state.last] >= contact_threshold:
                # a placement only changes the assembly near the newcomer: a pose found against it
                # replaces the previous one when it scores higher
                fresh = register_pair(newcomer, frags[f], cfg, rng, judge=score, seeds=seeds(f))
                if fresh is not None and fresh.score > hyp.score:
                    hyp = fresh
        else:
            hyp = register_pair(target, frags[f], cfg, rng, judge=score, seeds=seeds(f))
        if hyp is None:
            continue
        mated_t, mated_f, _ = mated(target, frags[f], hyp.transform, tol)
        parents = owner[mated_t]
        state.attempts[f] = Placement(f, int(np.bincount(parents).argmax()) if len(parents) else sorted(poses)[0], hyp)
        if hyp.penetration <= max_penetration and hyp.coverage >= min_share:
            gain = float(target_area[mated_t].sum() + areas[f][mated_f].sum())
            out.append((hyp.score * min(1.0, max(0.0, hyp.margin) / clear_margin), state.attempts[f], mated_t, mated_f, gain))
    if not out:
        return None
    return sorted(out, key=lambda c: -c[0]), owner, local


def _place(state: _State, candidate: _Candidate, owner: np.ndarray, local: np.ndarray, fracture_area: float) -> _State:
    """``state`` with the candidate placed and the samples it mated on both sides consumed."""
    _, placement, mated_t, mated_f, gain = candidate
    exposed = {i: e.copy() for i, e in state.exposed.items()}
    exposed[placement.fragment][mated_f] = False
    for o in np.unique(owner[mated_t]):
        exposed[int(o)][local[mated_t[owner[mated_t] == o]]] = False
    return _State({**state.poses, placement.fragment: placement.pose}, exposed, [*state.placements, placement], dict(state.attempts),
                  state.value + gain / max(fracture_area, 1e-12))


def _distinct(states: list[_State], tol: float) -> list[_State]:
    """``states`` without those placing the same fragments at the same poses as an earlier one
    (the same assembly reached in another order)."""
    kept: list[_State] = []
    for s in states:
        if not any(s.poses.keys() == k.poses.keys() and all(same_pose(s.poses[f], k.poses[f], 10.0, 5 * tol) for f in s.poses) for k in kept):
            kept.append(s)
    return kept
