"""``fracture_match``: poses from registering the predicted fracture patches of predicted contacts.

1. Given per-sample partner probabilities, a pair (i, j) registers the samples of i likely
   touching j against those of j likely touching i. Without them, each fragment's dense samples
   are split into smooth patches at creases; patches whose mean predicted fracture probability
   reaches ``fracture_threshold`` are its fracture patches (one per neighbour, roughly), so a pair
   registers patch to patch rather than region to region. Where the split merged the band into
   the outer surface (no crease between them), the band itself is the fracture (``band_fallback``).
2. The ``assembly`` (a nested component, kind ``assembly``) turns pairwise registrations
   (:func:`sare_registrars.pairwise.register_pair`) into poses: ``greedy``
   (:mod:`sare_registrars.greedy`) grows the assembly from the anchor, each candidate registered
   against the fracture samples the placed fragments leave exposed, so no partner labels are
   needed; ``tree`` (:mod:`sare_registrars.tree`) registers every predicted contact pair and
   chains the best along a spanning tree. Pairs below ``contact_threshold`` are never registered.
3. A joint refinement fits each placed fragment to all its placed neighbours; a placed fragment
   that ends up inside another, or touching none, is given back to the generative pass.
4. Regrouping (:mod:`sare_registrars.regroup`, ``regroup`` passes): each free fragment alone,
   and all free fragments together, is registered as one body against the rest, and the move is
   kept when the whole assembly then mates clearly more of its fracture area (a subassembly
   flipped or turned together, which no single placement repairs).

Confidence is shared by the fragments of one subassembly: the mean, over its free fragments, of
the smaller of each one's final contact share and the mated share that placed it. A right
assembly mates nearly all its fracture surface, while a wrong placement strands its
neighbours' surfaces too, so how well the whole subassembly mates tracks each pose's correctness
better than one fragment's own evidence (measured 2026-12-19: `docs/results/rotation/README.md`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Annotated

import numpy as np

from sare.interfaces import Assembly, PairEvidence, Registrar, Registration, SurfacePoints
from sare.value_ranges import Bounds
from sare_registrars.assembly import Context, joint_refine, placement_evidence
from sare_registrars.greedy import mated_share, sample_area
from sare_registrars.pairwise import PairSettings, PreparedFragment
from sare_registrars.regroup import regroup

#: how per-pair patches are formed from partner probabilities: ``crease`` gives each sample of the
#: crisp fracture surfaces (smooth patches inside the predicted band) to its likeliest partner;
#: ``given`` takes the samples as the probabilities mark them (sharp labels, e.g. ground truth)
PAIR_PATCHES = ("crease", "given")

Share = Annotated[float, Bounds(ge=0, le=1)]
Count = Annotated[int, Bounds(ge=1)]
Positive = Annotated[float, Bounds(gt=0)]


class FractureMatch(Registrar):
    """``assembly``: how registrations become poses (a node of kind ``assembly``: ``greedy`` or
    ``tree``, with their own parameters); ``region_rotations``: uniform rotations tried for the
    whole fracture regions of a registration; ``searches``: independent searches of the whole
    assembly, each its own random stream, of which the one whose final poses mate the largest
    share of all fracture area wins (1: one); ``band_fallback``: a fragment whose crisp fracture
    patches hold less than this share of its predicted band takes the band itself as its fracture
    surface (0: never); ``regroup``: passes of group moves after the joint refinement (0: none), a
    move kept when it raises the share of all fracture area mated by more than ``regroup_gain``."""

    TEST_CONFIG = {"random_rotations": 64, "twists": 24}

    def __init__(
        self,
        assembly: Assembly = "greedy",  # type: ignore[assignment]  # a recipe node; the registry builds it
        fracture_threshold: Share = 0.5,
        contact_threshold: Share = 0.3,
        crease_angle: Positive = 35.0,
        min_patch_share: Share = 0.03,
        twists: Annotated[int, Bounds(ge=0)] = 24,
        tilt_deg: float = 12.0,
        random_rotations: Annotated[int, Bounds(ge=0)] = 32,
        subsample: Count = 96,
        refine_top: Count = 2,
        patch_pairs: Count = 4,
        icp_iterations: Annotated[int, Bounds(ge=0)] = 15,
        tolerance: Positive = 2.0,
        penetration_weight: float = 3.0,
        max_penetration: Share = 0.05,
        sweeps: Annotated[int, Bounds(ge=0)] = 2,
        pair_patches: str = "crease",
        region_rotations: Annotated[int, Bounds(ge=0)] = 1000,
        searches: Count = 1,
        band_fallback: Share = 0.5,
        regroup: Annotated[int, Bounds(ge=0)] = 1,
        regroup_gain: Share = 0.05,
    ):
        if not isinstance(assembly, Assembly):
            raise TypeError(f"assembly must be a sare.interfaces.Assembly (in a recipe: a node such as {{name: greedy}}), got {assembly!r}")
        if pair_patches not in PAIR_PATCHES:
            raise ValueError(f"pair_patches must be one of {', '.join(PAIR_PATCHES)}, got '{pair_patches}'")
        self.assembly, self.pair_patches = assembly, pair_patches
        self.fracture_threshold, self.contact_threshold = fracture_threshold, contact_threshold
        self.crease_angle, self.min_patch_share = crease_angle, min_patch_share
        self.max_penetration, self.sweeps, self.tolerance = max_penetration, sweeps, tolerance
        self.searches, self.band_fallback, self.regroup, self.regroup_gain = searches, band_fallback, regroup, regroup_gain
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
        initial: np.ndarray | None = None,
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
        context = Context(self.pair, self.contact_threshold, self.max_penetration, tol, touching, None if initial is None else np.asarray(initial, float))
        found = [self._search(frags, contact_sym, roots, context, rng) for rng in streams]
        best = found[0]
        if len(found) > 1:  # the areas only matter to choose between searches
            areas = [sample_area(f) for f in frags]
            best = max(found, key=lambda s: mated_share(frags, areas, s[0], tol))
        poses, mated, edges, seeded = best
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
        return Registration(rotations, translations, placed, confidence, edges, components,
                            from_flow=None if initial is None else tuple(sorted(f for f in seeded if f in poses)))

    def _search(self, frags: list[PreparedFragment], contact_sym: np.ndarray, roots: list[int], context: Context,
                rng: np.random.Generator) -> tuple[dict[int, np.ndarray], dict[int, float], list[PairEvidence], set[int]]:
        """One search of the whole assembly: (final poses, each placed free fragment's mated share
        (the smaller of its final contact share and the share that placed it), pair evidence, the
        fragments placed from a flow seed)."""
        tol = context.tol
        poses, via, edges = self.assembly.assemble(frags, contact_sym, roots, context, rng)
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
        return poses, mated, edges, {f for f, e in via.items() if e.seeded}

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
