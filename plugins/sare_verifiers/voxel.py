"""SARe-Refine's geometric verification of predicted contact edges on voxel sets.

For every object, candidate edges come from the predicted contact matrix (symmetrised as
``(A + A^T) / 2``): a pair is a candidate when its score reaches ``threshold`` *or* it is among the
``top_k`` partners of either fragment. Each fragment is placed by the rigid pose fitted (Kabsch)
from its input-frame queries to the first-pass assembled queries ``coords``; normals and the
fragment's dense surface samples (``batch.dense_coord``, denser than the queries) follow the
pose. Then, for a candidate (i, j):

1. **Interpenetration** ``r_ij = |S_i ∩ S_j| / min(|S_i|, |S_j|)``; the pair is discarded when
   ``r_ij > tau_overlap``. ``S_i`` is a *volume*, not the raw surface: the voxels whose centres lie
   inside the fragment (sign of the distance to the nearest oriented dense samples, see
   :func:`sare.geometry.voxels.interior`) united with the voxels of its queries that are *not*
   predicted fracture region. Raw surface voxels of two correctly mating pieces coincide along the
   whole fracture surface, so they would score a true contact as overlapping. With the fracture
   band removed, mating pieces only share voxels along the rim where fracture surface meets outer
   surface (r ≈ 0), while a pair pushed into each other shares interior volume (solids) or outer
   surface (thin shells, whose walls hold no voxel centre), and r grows with the penetration.
   The inside test uses the dense samples because at query density (about one query per voxel
   face) its sign errors near the fracture surface made small mating pieces look interpenetrating.
2. **Fracture match**: ``F_i`` are the voxels of fragment i's queries with
   ``frac_prob > frac_threshold``. With ``c_ij = |F_i ∩ dilate(F_j, tolerance_voxels)|``, the
   mutual match is ``min(c_ij, c_ji) / min(|F_i|, |F_j|)``; the pair is kept when it is at least
   ``min_match``. The smaller region is the denominator because a fragment's fracture region is
   shared among all its neighbours.

Connected components of kept edges with at least ``min_component`` fragments are the stable
subassemblies. Coordinates are the batch's normalised units, so ``voxel_size`` is in those units;
it should not be finer than the query spacing, and fragments thinner than a voxel in every
direction cannot be judged.

Defaults, measured on six warped-Voronoi objects (vase, bowl, box, blob, mug, bottle; K = 6-16,
5120 queries) at their GT poses with GT fracture labels, every pair a candidate: true contacts
have r median 0.008 / max 0.18 (``tau_overlap = 0.3`` rejects none); the fracture match of true
contacts has median 0.32 and 10th percentile 0.11 while non-contacts stay <= 0.095, so
``min_match = 0.1`` keeps 94 % of the 139 true contacts and none of the 163 non-contacts
(0.2 would keep 76 %).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from sare.batch import QueryBatch, counts_from_offsets
from sare.geometry import voxels
from sare.geometry.kabsch import apply_segments, kabsch_segments
from sare.interfaces import EdgeDecision, ObjectVerification, Verifier

#: dense samples whose plane distances decide whether a voxel centre is inside a fragment
INSIDE_NEIGHBOURS = 3


def candidate_edges(scores: np.ndarray, threshold: float, top_k: int) -> list[tuple[int, int]]:
    """Pairs i < j of a symmetric (K, K) score matrix, best score first."""
    k = len(scores)
    chosen = scores >= threshold
    if top_k > 0 and k > 1:
        off = np.where(np.eye(k, dtype=bool), -np.inf, scores)
        best = np.argsort(-off, axis=1, kind="stable")[:, : min(top_k, k - 1)]
        rows = np.repeat(np.arange(k), best.shape[1])
        chosen[rows, best.ravel()] = True
    chosen = chosen | chosen.T
    pairs = [(i, j) for i in range(k) for j in range(i + 1, k) if chosen[i, j]]
    return sorted(pairs, key=lambda e: (-scores[e], e))


def components(k: int, edges: list[tuple[int, int]]) -> list[list[int]]:
    """Connected components (sorted index lists) of an undirected graph on k nodes."""
    parent = list(range(k))

    def root(x: int) -> int:
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    for i, j in edges:
        parent[root(i)] = root(j)
    groups: dict[int, list[int]] = {}
    for x in range(k):
        groups.setdefault(root(x), []).append(x)
    return list(groups.values())


class _Fragment:
    """Voxel sets of one placed fragment, computed on first use: ``points``/``fracture`` are its
    queries, ``surface``/``normals`` the dense samples (the queries when it has none)."""

    def __init__(
        self,
        points: np.ndarray,
        fracture: np.ndarray,
        surface: np.ndarray,
        normals: np.ndarray,
        verifier: VoxelVerifier,
    ):
        self.points, self.fracture, self.surface, self.normals = points, fracture, surface, normals
        self.v = verifier
        self._solid: np.ndarray | None = None
        self._frac: np.ndarray | None = None

    @property
    def solid(self) -> np.ndarray:
        if self._solid is None:
            size = self.v.voxel_size
            shell = voxels.occupied(self.points[~self.fracture], size)
            inside = voxels.interior(self.surface, self.normals, size, k=INSIDE_NEIGHBOURS)
            self._solid = np.union1d(shell, inside)
        return self._solid

    @property
    def frac(self) -> np.ndarray:
        if self._frac is None:
            self._frac = voxels.occupied(self.points[self.fracture], self.v.voxel_size)
        return self._frac


class VoxelVerifier(Verifier):
    """Interpenetration + fracture-region verification of predicted contacts (module docstring)."""

    def __init__(
        self,
        threshold: float = 0.5,
        top_k: int = 2,
        voxel_size: float = 0.05,
        tau_overlap: float = 0.3,
        frac_threshold: float = 0.5,
        tolerance_voxels: int = 1,
        min_match: float = 0.1,
        min_component: int = 2,
    ):
        if voxel_size <= 0:
            raise ValueError(f"voxel_size must be positive, got {voxel_size}")
        if top_k < 0 or tolerance_voxels < 0 or min_component < 1:
            raise ValueError("top_k and tolerance_voxels must be >= 0 and min_component >= 1")
        self.threshold, self.top_k, self.voxel_size = threshold, top_k, voxel_size
        self.tau_overlap, self.frac_threshold = tau_overlap, frac_threshold
        self.tolerance_voxels, self.min_match, self.min_component = tolerance_voxels, min_match, min_component

    def check_pair(self, a: _Fragment, b: _Fragment, score: float, i: int, j: int) -> EdgeDecision:
        smaller = min(len(a.solid), len(b.solid))
        overlap = voxels.count_common(a.solid, b.solid) / smaller if smaller else 0.0
        if overlap > self.tau_overlap:
            return EdgeDecision(
                i,
                j,
                score,
                False,
                f"interpenetration {overlap:.2f} > {self.tau_overlap:.2f}",
                overlap=overlap,
            )
        smaller = min(len(a.frac), len(b.frac))
        match = 0.0
        if smaller:
            tol = self.tolerance_voxels
            c_ab = voxels.count_common(a.frac, voxels.dilate(b.frac, tol))
            c_ba = voxels.count_common(b.frac, voxels.dilate(a.frac, tol))
            match = min(c_ab, c_ba) / smaller
        if match < self.min_match:
            reason = f"fracture regions do not meet ({match:.2f} < {self.min_match:.2f})"
            return EdgeDecision(i, j, score, False, reason, overlap=overlap, fracture_match=match)
        return EdgeDecision(i, j, score, True, "kept", overlap=overlap, fracture_match=match)

    @torch.no_grad()
    def verify(
        self, coords: Tensor, frac_prob: Tensor, contact_prob: Tensor, batch: QueryBatch
    ) -> list[ObjectVerification]:
        rot, t = kabsch_segments(batch.coord_in, coords, batch.offset_part)
        placed = apply_segments(rot, t, batch.coord_in, batch.offset_part).double().cpu().numpy()
        query_n = (rot[batch.part] @ batch.normal_in[..., None])[..., 0].double().cpu().numpy()
        fracture = (frac_prob > self.frac_threshold).cpu().numpy()
        ends = batch.offset_part.cpu().numpy()
        starts = ends - batch.part_counts().cpu().numpy()
        dense = apply_segments(rot, t, batch.dense_coord, batch.offset_dense).double().cpu().numpy()
        dense_n = (rot[batch.dense_part()] @ batch.dense_normal[..., None])[..., 0].double().cpu().numpy()
        d_ends = batch.offset_dense.cpu().numpy()
        d_starts = d_ends - counts_from_offsets(batch.offset_dense).cpu().numpy()
        part_obj, part_local = batch.part_obj.cpu().numpy(), batch.part_local.cpu().numpy()
        results = []
        for b in range(batch.num_objects):
            k = int(batch.num_parts[b])
            glob = np.empty(k, dtype=np.int64)
            members = np.flatnonzero(part_obj == b)
            glob[part_local[members]] = members
            frags = []
            for g in glob:
                s, e, ds, de = starts[g], ends[g], d_starts[g], d_ends[g]
                surface, normals = (dense[ds:de], dense_n[ds:de]) if de > ds else (placed[s:e], query_n[s:e])
                frags.append(_Fragment(placed[s:e], fracture[s:e], surface, normals, self))
            a = contact_prob[b, :k, :k].double().cpu().numpy()
            scores = (a + a.T) / 2
            edges = [
                self.check_pair(frags[i], frags[j], float(scores[i, j]), i, j)
                for i, j in candidate_edges(scores, self.threshold, self.top_k)
            ]
            kept = [(e.first, e.second) for e in edges if e.kept]
            stable = sorted(x for c in components(k, kept) if len(c) >= self.min_component for x in c)
            results.append(ObjectVerification(edges=edges, stable=stable))
        return results


