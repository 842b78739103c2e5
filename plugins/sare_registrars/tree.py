"""``assembly: tree``: every predicted contact pair registered on its own, the best chained
along a maximum-score spanning tree from the roots.

With the partner head's per-pair patches (the samples of i likely touching j against those of j
likely touching i) a pair registers patch to patch; without them, or with too few samples on a
side, it searches the whole fracture regions. A pair is kept when the mating patches cover each
other (``min_coverage``) without interpenetration (the registrar's ``max_penetration``).
"""

from __future__ import annotations

import heapq
from collections.abc import Sequence
from typing import Annotated

import numpy as np

from sare.interfaces import Assembly, PairEvidence
from sare.value_ranges import Bounds
from sare_registrars.assembly import Context
from sare_registrars.pairwise import PreparedFragment, register_pair

#: fewest samples on each side for a per-pair patch registration
MIN_PAIR_SAMPLES = 30


class Tree(Assembly):
    """``min_coverage``: the smallest mated share of the smaller patch for a pair to be kept."""

    def __init__(self, min_coverage: Annotated[float, Bounds(ge=0, le=1)] = 0.3):
        self.min_coverage = min_coverage

    def assemble(self, fragments: Sequence[PreparedFragment], contact_prob: np.ndarray, roots: Sequence[int], context: Context,
                 rng: np.random.Generator) -> tuple[dict[int, np.ndarray], dict[int, PairEvidence], list[PairEvidence]]:
        edges = self._pair_edges(list(fragments), contact_prob, list(roots), context, rng)
        poses, via = spanning_tree(len(fragments), list(roots), edges)
        return poses, via, edges

    def _pair_edges(self, frags: list[PreparedFragment], contact_sym: np.ndarray, roots: list[int], context: Context,
                    rng: np.random.Generator) -> list[PairEvidence]:
        """Every predicted contact pair registered (per-pair patches when the context has them)."""
        k, touching = len(frags), context.touching
        edges: list[PairEvidence] = []
        for i in range(k):
            for j in range(i + 1, k):
                prob = float(contact_sym[i, j])
                if i in roots and j in roots:
                    continue
                if prob < context.contact_threshold:
                    edges.append(PairEvidence(i, j, False, "no predicted contact", contact_prob=prob))
                    continue
                pair = None if touching is None else (np.flatnonzero(touching[i][:, j]), np.flatnonzero(touching[j][:, i]))
                if pair is not None and min(len(pair[0]), len(pair[1])) < MIN_PAIR_SAMPLES:
                    pair = None  # too little assigned to this pair: search the whole fracture regions
                hyp = register_pair(frags[i], frags[j], context.pair, rng, pair, seeds=context.seeds(j, i))
                if hyp is None:
                    edges.append(PairEvidence(i, j, False, "no fracture patch", contact_prob=prob))
                    continue
                reason = ("penetrates" if hyp.penetration > context.max_penetration
                          else "low coverage" if hyp.coverage < self.min_coverage else "registered")
                edges.append(PairEvidence(i, j, reason == "registered", reason, hyp.fit, hyp.rmse, hyp.penetration, hyp.coverage,
                                          prob, hyp.score, hyp.margin, hyp.transform, hyp.seeded))
        return edges


def spanning_tree(k: int, roots: list[int], edges: list[PairEvidence]) -> tuple[dict[int, np.ndarray], dict[int, PairEvidence]]:
    """World poses (fragment frame -> assembled frame) reachable from ``roots`` (identity) over
    kept edges, highest score first (Prim); and the tree edge that placed each fragment."""
    poses = {r: np.eye(4) for r in roots}
    via: dict[int, PairEvidence] = {}
    adjacency: dict[int, list[PairEvidence]] = {i: [] for i in range(k)}
    for e in edges:
        if e.kept and e.transform is not None:
            adjacency[e.first].append(e)
            adjacency[e.second].append(e)
    heap: list[tuple[float, int, int]] = []
    counter = 0

    def push(node: int) -> None:
        nonlocal counter
        for e in adjacency[node]:
            other = e.second if e.first == node else e.first
            if other not in poses:
                heapq.heappush(heap, (-e.score, counter, edges.index(e)))
                counter += 1

    for r in roots:
        push(r)
    while heap:
        _, _, index = heapq.heappop(heap)
        e = edges[index]
        if e.first in poses and e.second in poses:
            continue
        assert e.transform is not None
        if e.first in poses:  # transform maps second's frame into first's
            new, pose = e.second, poses[e.first] @ e.transform
        else:
            new, pose = e.first, poses[e.second] @ np.linalg.inv(e.transform)
        poses[new], via[new] = pose, e
        push(new)
    return poses, via
