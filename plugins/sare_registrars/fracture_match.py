"""``fracture_match``: poses from registering the predicted fracture patches of predicted contacts.

1. Given per-sample partner probabilities, a pair (i, j) registers the samples of i likely
   touching j against those of j likely touching i. Without them, each fragment's dense samples
   are split into smooth patches at creases; patches whose mean predicted fracture probability
   reaches ``fracture_threshold`` are its fracture patches (one per neighbour, roughly), so a pair
   registers patch to patch rather than region to region. Where the split merged the band into
   the outer surface (no crease between them), the band itself is the fracture (``band_fallback``).
2. Every pair whose predicted contact probability reaches ``contact_threshold`` is registered
   (:func:`sare_registrars.pairwise.register_pair`) and kept when the mating patches cover each
   other (``min_coverage``) without interpenetration (``max_penetration``).
3. A maximum-score spanning tree from the anchor (and fixed fragments) chains the pairwise poses;
   a joint refinement fits each placed fragment to all its placed neighbours; a placed fragment
   that ends up inside another, or touching none, is given back to the generative pass.
4. Regrouping (:mod:`sare_registrars.regroup`, ``regroup`` passes): each free fragment alone,
   and all free fragments together, is registered as one body against the rest, and the move is
   kept when the whole assembly then mates clearly more of its fracture area (a subassembly
   flipped or turned together, which no single placement repairs).

With ``assembly: greedy`` steps 1-3 are replaced by :mod:`sare_registrars.greedy`: the assembly
grows from the anchor, each candidate registered against the fracture samples the placed
fragments leave exposed, so no partner labels are needed; when it mates too little of the
fracture surface it is grown again from other fragments and the one that mates most is kept;
the joint refinement and regrouping follow.

Confidence is shared by the fragments of one subassembly: the mean, over its free fragments, of
the smaller of each one's final contact share and the mated share that placed it. A right
assembly mates nearly all its fracture surface, while a wrong placement strands its
neighbours' surfaces too, so how well the whole subassembly mates tracks each pose's correctness
better than one fragment's own evidence (measured 2026-12-19: `docs/results/rotation/README.md`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from sare.interfaces import PairEvidence, Registrar, Registration, SurfacePoints
from sare_registrars.assembly import joint_refine, placement_evidence, spanning_tree
from sare_registrars.greedy import greedy_assembly, mated_share, restarted_assembly, sample_area
from sare_registrars.pairwise import PairSettings, PreparedFragment, register_pair
from sare_registrars.regroup import regroup

#: how per-pair patches are formed from partner probabilities: ``crease`` gives each sample of the
#: crisp fracture surfaces (smooth patches inside the predicted band) to its likeliest partner;
#: ``given`` takes the samples as the probabilities mark them (sharp labels, e.g. ground truth)
PAIR_PATCHES = ("crease", "given")
#: how pairwise evidence becomes poses: ``tree`` registers every predicted contact pair and chains
#: the best along a spanning tree; ``greedy`` grows the assembly from the anchor, registering each
#: candidate against the fracture surface the placed fragments leave exposed (no partner labels)
ASSEMBLIES = ("tree", "greedy")
#: fewest samples on each side for a per-pair patch registration
MIN_PAIR_SAMPLES = 30


class FractureMatch(Registrar):
    """``assembly``: one of :data:`ASSEMBLIES`; ``region_rotations``: uniform rotations tried for
    the whole fracture regions of a registration; ``min_mated_share`` (greedy): the smallest share
    of a fragment's fracture area that must mate for it to be placed; ``beam`` (greedy): partial
    assemblies kept per round (1: plain greedy); ``starts`` (greedy, anchor only): while the
    assembly mates less than ``enough`` of all fracture area, it is grown again from up to
    ``starts`` - 1 other fragments and the one that mates most is kept (1: the anchor only);
    ``searches``: independent searches of the whole assembly, each its own random stream, of
    which the one whose final poses mate the largest share of all fracture area wins (1: one);
    ``band_fallback``: a fragment whose crisp fracture patches hold less than this share of its
    predicted band takes the band itself as its fracture surface (0: never); ``regroup``: passes of
    group moves after the joint refinement (0: none), a move kept when it raises the share of all
    fracture area mated by more than ``regroup_gain``."""

    TEST_CONFIG = {"random_rotations": 64, "twists": 24}

    def __init__(
        self,
        fracture_threshold: float = 0.5,
        contact_threshold: float = 0.3,
        crease_angle: float = 35.0,
        min_patch_share: float = 0.03,
        twists: int = 24,
        tilt_deg: float = 12.0,
        random_rotations: int = 32,
        subsample: int = 96,
        refine_top: int = 2,
        patch_pairs: int = 4,
        icp_iterations: int = 15,
        tolerance: float = 2.0,
        penetration_weight: float = 3.0,
        min_coverage: float = 0.3,
        max_penetration: float = 0.05,
        sweeps: int = 2,
        clear_margin: float = 0.1,
        pair_patches: str = "crease",
        region_rotations: int = 1000,
        assembly: str = "greedy",
        min_mated_share: float = 0.05,
        beam: int = 1,
        starts: int = 5,
        enough: float = 0.8,
        searches: int = 1,
        band_fallback: float = 0.5,
        regroup: int = 1,
        regroup_gain: float = 0.05,
    ):
        for name, value in (("fracture_threshold", fracture_threshold), ("contact_threshold", contact_threshold),
                            ("min_coverage", min_coverage), ("max_penetration", max_penetration), ("min_patch_share", min_patch_share),
                            ("min_mated_share", min_mated_share), ("enough", enough), ("band_fallback", band_fallback),
                            ("regroup_gain", regroup_gain)):
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"{name} must lie in [0, 1], got {value}")
        for name, count in (("beam", beam), ("starts", starts), ("searches", searches)):
            if count < 1:
                raise ValueError(f"{name} must be at least 1, got {count}")
        if regroup < 0:
            raise ValueError(f"regroup must be at least 0, got {regroup}")
        if tolerance <= 0 or crease_angle <= 0:
            raise ValueError("tolerance and crease_angle must be positive")
        if pair_patches not in PAIR_PATCHES:
            raise ValueError(f"pair_patches must be one of {', '.join(PAIR_PATCHES)}, got '{pair_patches}'")
        if assembly not in ASSEMBLIES:
            raise ValueError(f"assembly must be one of {', '.join(ASSEMBLIES)}, got '{assembly}'")
        self.pair_patches, self.assembly, self.min_mated_share = pair_patches, assembly, min_mated_share
        self.fracture_threshold, self.contact_threshold = fracture_threshold, contact_threshold
        self.crease_angle, self.min_patch_share = crease_angle, min_patch_share
        self.min_coverage, self.max_penetration, self.sweeps, self.tolerance = min_coverage, max_penetration, sweeps, tolerance
        self.clear_margin, self.beam, self.starts, self.enough, self.searches = clear_margin, beam, starts, enough, searches
        self.band_fallback, self.regroup, self.regroup_gain = band_fallback, regroup, regroup_gain
        self.pair = PairSettings(twists, tilt_deg, random_rotations, subsample, refine_top, icp_iterations, tolerance,
                                 penetration_weight, patch_pairs, region_rotations)

    def register(
        self,
        surfaces: Sequence[SurfacePoints],
        frac_prob: Sequence[np.ndarray],
        contact_prob: np.ndarray,
        anchor: int,
        fixed: Sequence[int] = (),
        seed: int = 0,
        partner_prob: Sequence[np.ndarray] | None = None,
    ) -> Registration:
        k = len(surfaces)
        touching = None if partner_prob is None else [self._pair_masks(np.asarray(p)[:, :k]) for p in partner_prob]
        given = touching if self.pair_patches == "given" else None  # fracture masks as the partners mark them
        frags = [PreparedFragment.build(s.points, s.normals, np.asarray(p), self.fracture_threshold, self.crease_angle, self.min_patch_share,
                                        None if given is None else given[f].any(1), self.band_fallback)
                 for f, (s, p) in enumerate(zip(surfaces, frac_prob))]
        if touching is not None and given is None:  # crisp fracture surfaces, split among partners
            touching = [t & frag.fracture[:, None] for t, frag in zip(touching, frags)]
        roots = sorted({anchor, *fixed})
        contact_sym = 0.5 * (np.asarray(contact_prob) + np.asarray(contact_prob).T)
        tol = self.tolerance * max(f.spacing for f in frags)
        # search 0 draws from the object's seed itself, so `searches: 1` is the single search
        streams = [np.random.default_rng(seed)] + [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(self.searches - 1)]
        found = [self._search(frags, contact_sym, roots, touching, rng, tol) for rng in streams]
        best = found[0]
        if len(found) > 1:  # the areas only matter to choose between searches
            areas = [sample_area(f) for f in frags]
            best = max(found, key=lambda s: mated_share(frags, areas, s[0], tol))
        poses, mated, edges = best
        components = _components(k, poses, edges)
        confidence = np.zeros(k)
        for group in components:
            free = [mated[f] for f in group if f in mated]
            for f in group:
                confidence[f] = 1.0 if f in roots else float(np.mean(free))
        rotations, translations = np.tile(np.eye(3), (k, 1, 1)), np.zeros((k, 3))
        placed = np.zeros(k, bool)
        for f, pose in poses.items():
            rotations[f], translations[f], placed[f] = pose[:3, :3], pose[:3, 3], True
        return Registration(rotations, translations, placed, confidence, edges, components)

    def _search(self, frags: list[PreparedFragment], contact_sym: np.ndarray, roots: list[int], touching: list[np.ndarray] | None,
                rng: np.random.Generator, tol: float) -> tuple[dict[int, np.ndarray], dict[int, float], list[PairEvidence]]:
        """One search of the whole assembly: (final poses, each placed free fragment's mated share
        (the smaller of its final contact share and the share that placed it), pair evidence)."""
        if self.assembly == "greedy":
            poses, via, edges = self._greedy(frags, contact_sym, roots, rng)
        else:
            edges = self._pair_edges(frags, contact_sym, roots, touching, rng)
            poses, via = spanning_tree(len(frags), roots, edges)
        poses = joint_refine(frags, poses, roots, tol, self.sweeps)
        if self.regroup:
            poses = regroup(frags, [sample_area(f) for f in frags], poses, roots, self.pair, rng, tol, self.max_penetration,
                            self.regroup_gain, self.regroup)
        mated = {}
        for f in [i for i in list(poses) if i not in roots]:
            share, penetration = placement_evidence(frags, poses, f, tol)
            if penetration > 2 * self.max_penetration or share == 0.0:
                del poses[f]
                continue
            mated[f] = min(share, via[f].coverage)
        return poses, mated, edges

    def _greedy(self, frags: list[PreparedFragment], contact_sym: np.ndarray, roots: list[int], rng: np.random.Generator
                ) -> tuple[dict[int, np.ndarray], dict[int, PairEvidence], list[PairEvidence]]:
        """Poses from :func:`greedy_assembly`; each free fragment's evidence as an edge from the
        placed fragment it mates most with."""
        settings = (self.pair, rng, self.contact_threshold, self.min_mated_share, self.max_penetration, self.clear_margin, self.beam)
        if len(roots) == 1 and self.starts > 1:
            poses, placements, _ = restarted_assembly(frags, contact_sym, roots[0], *settings, self.starts, self.enough)
        else:
            poses, placements, _ = greedy_assembly(frags, contact_sym, roots, *settings)
        via, edges = {}, []
        for p in placements:
            h, kept = p.hypothesis, p.fragment in poses
            reason = "registered" if kept else "penetrates" if h.penetration > self.max_penetration else "low coverage"
            relative = np.linalg.inv(poses[p.parent]) @ p.pose if kept else None
            edge = PairEvidence(p.parent, p.fragment, kept, reason, h.fit, h.rmse, h.penetration, h.coverage,
                                float(contact_sym[p.parent, p.fragment]), h.score, h.margin, relative)
            edges.append(edge)
            if kept:
                via[p.fragment] = edge
        tried = {p.fragment for p in placements}
        for f in range(len(frags)):
            if f not in poses and f not in tried:  # never in predicted contact with the assembly
                partner = max(poses, key=lambda o: contact_sym[f, o])
                edges.append(PairEvidence(partner, f, False, "no predicted contact", contact_prob=float(contact_sym[f, partner])))
        return poses, via, edges

    def _pair_edges(self, frags: list[PreparedFragment], contact_sym: np.ndarray, roots: list[int], touching: list[np.ndarray] | None,
                    rng: np.random.Generator) -> list[PairEvidence]:
        """Every predicted contact pair registered (per-pair patches when ``touching`` is given)."""
        k = len(frags)
        edges: list[PairEvidence] = []
        for i in range(k):
            for j in range(i + 1, k):
                prob = float(contact_sym[i, j])
                if i in roots and j in roots:
                    continue
                if prob < self.contact_threshold:
                    edges.append(PairEvidence(i, j, False, "no predicted contact", contact_prob=prob))
                    continue
                pair = None if touching is None else (np.flatnonzero(touching[i][:, j]), np.flatnonzero(touching[j][:, i]))
                if pair is not None and min(len(pair[0]), len(pair[1])) < MIN_PAIR_SAMPLES:
                    pair = None  # too little assigned to this pair: search the whole fracture regions
                hyp = register_pair(frags[i], frags[j], self.pair, rng, pair)
                if hyp is None:
                    edges.append(PairEvidence(i, j, False, "no fracture patch", contact_prob=prob))
                    continue
                reason = ("penetrates" if hyp.penetration > self.max_penetration
                          else "low coverage" if hyp.coverage < self.min_coverage else "registered")
                edges.append(PairEvidence(i, j, reason == "registered", reason, hyp.fit, hyp.rmse, hyp.penetration, hyp.coverage,
                                          prob, hyp.score, hyp.margin, hyp.transform))
        return edges

    def _pair_masks(self, partner: np.ndarray) -> np.ndarray:
        """(n, K) bool: per-pair patches, each sample given to its most likely partner when it is
        likely fracture surface at all (the partners' total reaches ``fracture_threshold``)."""
        out = np.zeros(partner.shape, bool)
        fracture = np.flatnonzero(partner.sum(1) >= self.fracture_threshold)
        out[fracture, partner[fracture].argmax(1)] = True
        return out


def _components(k: int, poses: dict[int, np.ndarray], edges: list[PairEvidence]) -> list[list[int]]:
    """Connected groups of placed fragments over kept edges."""
    label = {f: f for f in poses}

    def root(x: int) -> int:
        while label[x] != x:
            x = label[x]
        return x

    for e in edges:
        if e.kept and e.first in poses and e.second in poses:
            label[root(e.first)] = root(e.second)
    groups: dict[int, list[int]] = {}
    for f in sorted(poses):
        groups.setdefault(root(f), []).append(f)
    return sorted(groups.values())
