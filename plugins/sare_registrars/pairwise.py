"""Pairwise registration of two fragments' fracture patches under the mating convention.

Mating surfaces coincide with opposite outward normals. For a patch pair (P of fragment i, Q of
fragment j) the coarse search aligns Q's mean normal with -P's (tilted within a cone and twisted
about it) plus uniformly random rotations, each with the patch centroids aligned, and ranks them
by the trimmed distance of a subsample of Q to P with a penalty for non-opposed normals. The best
few are refined by trimmed point-to-point ICP on the patches (Kabsch on correspondences whose
normals oppose), then judged on the whole fragments: contact coverage of the patches, inlier
RMSE and interpenetration (the nearest-sample normal sign test).

Hand-written because it needs what the pip-installable registration libraries lack: the
opposed-normal constraint and a score that sees interpenetration (small_gicp and kiss-matcher
register overlapping views, not mating surfaces; Open3D is not pip-only here).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from sare_registrars.nearest import NearestGrid
from sare_registrars.patches import point_spacing, smooth_patches

#: normals of mating samples must oppose at least this much (cosine)
OPPOSED = -0.5
#: smallest smooth patch (samples) that can be a fracture facet
MIN_PATCH_POINTS = 10
#: largest fracture patches considered per fragment
MAX_PATCHES = 4
#: stand-in sample for an empty set (finite, for the KD-tree)
FAR = 1e9
#: samples per fragment used for the interpenetration and surface-continuity tests
PROBES = 400
#: samples per surface in the final, full-density ICP
FINE_POINTS = 4000
#: best roughly refined poses of a pair that get the full-density ICP
FINE_STARTS = 2
#: the whole regions get this many times ``refine_top`` starts, each ``DIVERSE_DEG`` from the others
REGION_STARTS = 3
DIVERSE_DEG = 20.0
#: samples per fragment standing for its closed surface in the winding-number inside test
DIPOLES = 1000


@dataclass
class PreparedFragment:
    """One fragment's samples with its KD-tree, spacing, fracture mask and fracture patches."""

    points: np.ndarray
    normals: np.ndarray
    fracture: np.ndarray  # (n,) bool
    tree: cKDTree
    region_tree: cKDTree  # over the fracture samples
    outer_tree: cKDTree  # over the other samples
    spacing: float
    patches: list[np.ndarray] = field(default_factory=list)  # indices of fracture patches
    probe: np.ndarray = field(default_factory=lambda: np.zeros(0, int))  # evenly spread samples for volume tests
    dipoles: np.ndarray = field(default_factory=lambda: np.zeros(0, int))  # samples of the winding-number test
    dipole_area: np.ndarray = field(default_factory=lambda: np.zeros(0))  # their area shares
    grids: dict[tuple[float, float], NearestGrid] = field(default_factory=dict, repr=False)  # :meth:`fracture_grid`'s
    members: list[tuple[slice, tuple[np.ndarray, np.ndarray]]] | None = None  # a composite's placed fragments: see :attr:`solids`

    @property
    def solids(self) -> list[tuple[slice, tuple[np.ndarray, np.ndarray]]]:
        """(its dipoles as a slice of :attr:`dipoles`, bounding box) per closed surface: the
        fragment itself, or each placed fragment of a composite."""
        return self.members if self.members is not None else [(slice(0, len(self.dipoles)), self.bounds)]

    def fracture_grid(self, voxel: float, margin: float) -> NearestGrid:
        """The nearest-sample grid over the fracture samples, built once per (voxel, margin): a
        round of the greedy assembly registers every candidate against one composite."""
        key = (voxel, margin)
        if key not in self.grids:
            self.grids[key] = NearestGrid(self.points[self.fracture], voxel, margin)
        return self.grids[key]

    @cached_property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """The samples' bounding box (lowest, highest corner)."""
        return self.points.min(0), self.points.max(0)

    @cached_property
    def area(self) -> np.ndarray:
        """(n,) area per sample: a disc holding the 6 nearest samples, split among them."""
        ring, _ = self.tree.query(self.points, k=min(7, len(self.points)))
        return np.pi * ring[:, -1] ** 2 / max(1, ring.shape[1] - 1)

    @classmethod
    def build(
        cls, points: np.ndarray, normals: np.ndarray, prob: np.ndarray, threshold: float, crease_deg: float, min_share: float,
        mask: np.ndarray | None = None, band_fallback: float = 0.0,
    ) -> PreparedFragment:
        """``mask`` (n,) bool: the fracture samples as given (per-pair patches), no crease split.
        ``band_fallback``: when the crisp patches hold fewer than this share of the band's samples
        (the crease split merged the band into the outer surface), the band itself is the fracture."""
        normals = normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
        tree = cKDTree(points)
        spacing = point_spacing(tree, points)
        if mask is not None:
            patches, fracture = [], np.asarray(mask, bool)
        else:
            # Crisp fracture surfaces from a soft band: the smooth patches (split at creases) that
            # lie mostly inside the predicted band. The outer surface extends far beyond the band.
            patches = [p for p in smooth_patches(points, normals, tree, spacing, crease_deg, 10, MIN_PATCH_POINTS) if prob[p].mean() >= threshold]
            fracture = np.zeros(len(points), bool)
            for p in patches:
                fracture[p] = True
            band = prob >= threshold
            if fracture.sum() < band_fallback * band.sum():
                fracture, patches = band, [np.flatnonzero(band)]
        region = np.flatnonzero(fracture)
        region_tree = cKDTree(points[region] if len(region) else np.full((1, 3), FAR))
        outer = np.flatnonzero(~fracture)
        outer_tree = cKDTree(points[outer] if len(outer) else np.full((1, 3), FAR))
        probe = np.linspace(0, len(points) - 1, min(PROBES, len(points))).astype(int)
        dipoles = np.linspace(0, len(points) - 1, min(DIPOLES, len(points))).astype(int)
        ring, _ = cKDTree(points[dipoles]).query(points[dipoles], k=min(7, len(dipoles)))
        dipole_area = np.pi * ring[:, -1] ** 2 / max(1, ring.shape[1] - 1)  # a disc holding the 6 nearest
        return cls(points, normals, fracture, tree, region_tree, outer_tree, spacing, patches[:MAX_PATCHES], probe, dipoles, dipole_area)


@dataclass
class Hypothesis:
    """``transform`` (4, 4) maps fragment j's frame into fragment i's; higher score is better."""

    transform: np.ndarray
    fit: float
    rmse: float
    penetration: float
    coverage: float
    score: float
    margin: float = 0.0  # score lead over the best clearly different pose (small: ambiguous)
    seeded: bool = False  # refined from a given start (the flow's pose), not from the coarse search


def _matrix(rot: np.ndarray, trans: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = rot, trans
    return out


def kabsch_np(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rigid (R, t) minimising ``|src @ R.T + t - dst|`` (reflection-safe)."""
    ms, md = src.mean(0), dst.mean(0)
    u, _, vt = np.linalg.svd((src - ms).T @ (dst - md))
    d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    rot = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    return rot, md - rot @ ms


def coarse_rotations(source_normal: np.ndarray, target_normal: np.ndarray, twists: int, tilt_deg: float, random: int, rng: np.random.Generator) -> np.ndarray:
    """(H, 3, 3) rotations taking ``source_normal`` near ``target_normal`` at every twist, plus
    ``random`` uniform rotations (for curved patches whose mean normal says little)."""
    out = [Rotation.random(random, random_state=rng).as_matrix()] if random else []
    a = source_normal / max(np.linalg.norm(source_normal), 1e-12)
    b = target_normal / max(np.linalg.norm(target_normal), 1e-12)
    if np.linalg.norm(source_normal) > 0.3 and np.linalg.norm(target_normal) > 0.3 and twists:
        perp = np.cross(b, [1.0, 0.0, 0.0] if abs(b[0]) < 0.9 else [0.0, 1.0, 0.0])
        perp /= np.linalg.norm(perp)
        axes = Rotation.from_rotvec(np.outer(np.linspace(0, 2 * np.pi, 6, endpoint=False), b)).apply(perp)
        targets = np.concatenate([b[None], Rotation.from_rotvec(axes * np.radians(tilt_deg)).apply(b)])  # b and 6 tilted about it
        angles = np.linspace(0, 2 * np.pi, twists, endpoint=False)
        twist = Rotation.from_rotvec((targets[:, None, :] * angles[None, :, None]).reshape(-1, 3))
        align = _aligning(a, targets).as_quat()
        out.append((twist * Rotation.from_quat(np.repeat(align, twists, axis=0))).as_matrix())
    return np.concatenate(out) if out else np.eye(3)[None]


def _aligning(a: np.ndarray, targets: np.ndarray) -> Rotation:
    """The smallest rotations taking unit vector ``a`` onto each unit row of ``targets`` (a half
    turn about an axis perpendicular to ``a`` where a target is opposite)."""
    axis = np.cross(a, targets)
    sine, cosine = np.linalg.norm(axis, axis=1), targets @ a
    perp = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
    axis = np.where(sine[:, None] > 1e-9, axis / np.maximum(sine, 1e-12)[:, None], perp / np.linalg.norm(perp))
    return Rotation.from_rotvec(axis * np.arctan2(sine, cosine)[:, None])


def coarse_costs(
    rots: np.ndarray, trans: np.ndarray, src: np.ndarray, src_n: np.ndarray, lookup: NearestGrid, target_n: np.ndarray, cap: float,
    shifts: int = 3,
) -> tuple[np.ndarray, np.ndarray]:
    """Per hypothesis: translation-only ICP steps from the given translations (patches that are
    only part of their mate are not centred on it), then the trimmed mean distance of ``src`` to
    the target samples (``lookup`` over them; ``target_n`` their normals), non-opposed normals
    counting as ``cap``. Returns (costs (H,), translations (H, 3)). The loop is compiled
    (:mod:`sare_registrars.kernels`), imported here so that loading the plugin compiles nothing."""
    from sare_registrars.kernels import coarse_search

    keep = max(1, int(0.7 * len(src)))
    return coarse_search(np.ascontiguousarray(rots, float), np.ascontiguousarray(trans, float), np.ascontiguousarray(src, float),
                         np.ascontiguousarray(src_n, float), lookup.points, np.ascontiguousarray(target_n, float), lookup.nearest,
                         lookup.low, float(lookup.voxel), lookup.shape, lookup.strides, float(cap), OPPOSED, shifts, keep)


def diverse(order: np.ndarray, rots: np.ndarray, count: int, degrees: float) -> list[int]:
    """The first ``count`` of ``order`` whose rotations differ by at least ``degrees`` from every
    one taken before (planar faces fit under every twist at nearly the same coarse cost, so the
    best few would otherwise be one twist); fewer if not enough differ."""
    quats = Rotation.from_matrix(rots).as_quat()
    limit = np.cos(np.radians(degrees) / 2)  # |q1 . q2| = cos(half the angle between the rotations)
    taken: list[int] = []
    for h in order:
        if not taken or np.abs(quats[taken] @ quats[h]).max() < limit:
            taken.append(int(h))
            if len(taken) == count:
                break
    return taken


def _plane_step(moved: np.ndarray, dst: np.ndarray, dst_n: np.ndarray, rot: np.ndarray, t: np.ndarray, point_weight: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """One linearised Gauss-Newton step of point-to-plane ICP with a small point-to-point term
    (the plane term removes the sampling noise along the surface, the point term keeps outlines
    from sliding); returns the updated (R, t)."""
    cross = np.cross(moved, dst_n)
    plane_j = np.concatenate([cross, dst_n], 1)  # d/d(omega, t) of (x' - p) . n
    plane_r = np.einsum("ij,ij->i", moved - dst, dst_n)
    skew = np.zeros((len(moved), 3, 3))
    skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = moved[:, 2], -moved[:, 1], moved[:, 0]
    skew -= skew.transpose(0, 2, 1)  # rows of -[x']x: d(omega x x')/d(omega)
    point_j = np.concatenate([skew, np.broadcast_to(np.eye(3), skew.shape)], 2).reshape(-1, 6)
    point_r = (moved - dst).reshape(-1)
    lhs = plane_j.T @ plane_j + point_weight * point_j.T @ point_j
    rhs = plane_j.T @ plane_r + point_weight * point_j.T @ point_r
    delta = -np.linalg.solve(lhs + 1e-9 * np.eye(6), rhs)
    step = Rotation.from_rotvec(delta[:3]).as_matrix()
    return step @ rot, step @ t + delta[3:]


def mating_icp(src: np.ndarray, src_n: np.ndarray, dst: np.ndarray, dst_n: np.ndarray, transform: np.ndarray, radius: float, min_radius: float,
               iterations: int, limit: int = 700) -> np.ndarray:
    """Symmetric point-to-point ICP of two mating surfaces (``transform`` maps src into dst's
    frame): correspondences both ways, within ``radius`` (shrinking to ``min_radius``) and with
    opposed normals. Matching both ways keeps the outlines aligned, so smooth, nearly planar
    patches do not slide along each other. Each side is thinned to ``limit`` samples."""
    if len(dst) < 3 or len(src) < 3:
        return transform
    src, src_n = _thin(src, src_n, limit)
    dst, dst_n = _thin(dst, dst_n, limit)
    dst_tree, src_tree = cKDTree(dst), cKDTree(src)
    rot, t = transform[:3, :3], transform[:3, 3]
    for _ in range(iterations):
        moved, moved_n = src @ rot.T + t, src_n @ rot.T
        # bounded queries prune the trees' search; a miss (inf, index n) is no correspondence
        d1, i1 = dst_tree.query(moved, distance_upper_bound=radius)
        d2, i2 = src_tree.query((dst - t) @ rot, distance_upper_bound=radius)  # dst in src's frame: same distances, no rebuild
        i1, i2 = np.minimum(i1, len(dst) - 1), np.minimum(i2, len(src) - 1)
        ok1 = (d1 < radius) & (np.einsum("ij,ij->i", moved_n, dst_n[i1]) < OPPOSED)
        ok2 = (d2 < radius) & (np.einsum("ij,ij->i", moved_n[i2], dst_n) < OPPOSED)
        if ok1.sum() + ok2.sum() < 6:
            break
        a = np.concatenate([src[ok1], src[i2[ok2]]])
        b = np.concatenate([dst[i1[ok1]], dst[ok2]])
        nb = np.concatenate([dst_n[i1[ok1]], dst_n[ok2]])
        new_rot, new_t = kabsch_np(a, b) if radius > min_radius else _plane_step(a @ rot.T + t, b, nb, rot, t)
        step = np.abs(new_rot - rot).max() + np.abs(new_t - t).max()
        rot, t = new_rot, new_t
        radius = max(0.8 * radius, min_radius)
        if step < 1e-6:
            break
    return _matrix(rot, t)


def _thin(points: np.ndarray, normals: np.ndarray, count: int) -> tuple[np.ndarray, np.ndarray]:
    """At most ``count`` evenly spread samples (deterministic)."""
    if len(points) <= count:
        return points, normals
    idx = np.linspace(0, len(points) - 1, count).astype(int)
    return points[idx], normals[idx]


def inside(points: np.ndarray, frag: PreparedFragment, margin: float) -> np.ndarray:
    """(n,) bool: points inside ``frag``'s closed surface and farther than ``margin`` from it.

    The generalised winding number of the oriented samples (each a dipole weighted by its share
    of the area) is ~1 inside and ~0 outside, for solids and thin shells alike, where the sign of
    the nearest sample's normal is only right close to the surface. Points outside the samples'
    bounding box are outside without the test. A composite of placed fragments is inside where
    it is inside one of them, each tested only for the points in its own bounding box, so the
    test costs what the nearby fragments cost, not the whole assembly."""
    # compiled: imported where used, so loading the plugin compiles nothing
    from sare_registrars.kernels import winding_numbers

    out = np.zeros(len(points), bool)
    low, high = frag.bounds
    boxed = np.flatnonzero(((points > low) & (points < high)).all(1))
    d, _ = frag.tree.query(points[boxed], distance_upper_bound=margin)
    clear = boxed[~np.isfinite(d)]  # no sample within the margin
    for dipoles, (solid_low, solid_high) in frag.solids:
        near = clear[((points[clear] > solid_low) & (points[clear] < solid_high)).all(1)]
        if len(near):
            src = frag.dipoles[dipoles]
            moment = frag.normals[src] * frag.dipole_area[dipoles, None]
            out[near] |= winding_numbers(np.ascontiguousarray(points[near]), frag.points[src], moment) > 0.5
    return out


def contact(points: np.ndarray, normals: np.ndarray, frag: PreparedFragment, tol: float) -> tuple[np.ndarray, np.ndarray]:
    """(in contact (n,) bool, distance (n,); inf beyond ``tol``): within ``tol`` of one of
    ``frag``'s fracture samples, with opposed normals."""
    region = np.flatnonzero(frag.fracture)
    if len(region) == 0:
        return np.zeros(len(points), bool), np.full(len(points), np.inf)
    d, idx = frag.region_tree.query(points, distance_upper_bound=tol)  # farther: inf, index len(region)
    opp = np.einsum("ij,ij->i", normals, frag.normals[region[np.minimum(idx, len(region) - 1)]])
    return (d < tol) & (opp < OPPOSED), d


def continuity(points: np.ndarray, normals: np.ndarray, frag: PreparedFragment, near: float) -> tuple[int, int]:
    """(outer samples of ``frag`` near ``points`` whose normals agree, all outer samples near):
    where two correctly mated fragments meet, their outer surfaces continue one another."""
    d, idx = frag.outer_tree.query(points, distance_upper_bound=near)
    hit = np.isfinite(d)
    if not hit.any():
        return 0, 0
    outer = np.flatnonzero(~frag.fracture)
    agree = np.einsum("ij,ij->i", normals[hit], frag.normals[outer[idx[hit]]]) > 0.5
    return int(agree.sum()), int(hit.sum())


def evaluate(fi: PreparedFragment, fj: PreparedFragment, p_idx: np.ndarray, q_idx: np.ndarray, transform: np.ndarray, tol: float, pen_weight: float) -> Hypothesis:
    """Judge ``transform`` (j -> i) on the whole fragments: fracture samples must meet fracture
    samples (a fracture strip pressed on an outer wall does not count), the outer surfaces must
    continue across the junction, and nothing may interpenetrate."""
    rot, t = transform[:3, :3], transform[:3, 3]
    pj, nj = fj.points @ rot.T + t, fj.normals @ rot.T
    inv_rot, inv_t = rot.T, -rot.T @ t
    pi, ni = fi.points @ inv_rot.T + inv_t, fi.normals @ inv_rot.T
    fr_j, fr_i = np.flatnonzero(fj.fracture), np.flatnonzero(fi.fracture)
    touch_j, dist_j = contact(pj[fr_j], nj[fr_j], fi, tol)
    touch_i, _ = contact(pi[fr_i], ni[fr_i], fj, tol)
    in_q, in_p = np.isin(fr_j, q_idx), np.isin(fr_i, p_idx)
    fit = float(touch_j[in_q].mean())
    coverage = min(fit, float(touch_i[in_p].mean()))  # both patches must be mated
    rmse = float(np.sqrt(np.mean(dist_j[touch_j] ** 2))) if touch_j.any() else float("inf")
    probe_j, probe_i = fj.probe, fi.probe
    penetration = max(float(inside(pj[probe_j], fi, tol).mean()), float(inside(pi[probe_i], fj, tol).mean()))
    outer_j = probe_j[~fj.fracture[probe_j]]
    agree, near = continuity(pj[outer_j], nj[outer_j], fi, 2 * tol)
    smooth = (agree + 1) / (near + 2)
    score = coverage * smooth - pen_weight * penetration
    return Hypothesis(transform, fit, rmse, penetration, coverage, score)


@dataclass(frozen=True)
class PairSettings:
    twists: int
    tilt_deg: float
    random_rotations: int
    subsample: int
    refine_top: int
    icp_iterations: int
    tolerance: float  # contact tolerance in units of the coarser sample spacing
    penetration_weight: float
    patch_pairs: int  # patch pairs refined per fragment pair, best coarse cost first
    region_rotations: int = 0  # uniform rotations tried for the whole regions (or the given pair); 0: random_rotations


#: ``judge(patch of i, patch of j, transform j -> i)``: the evidence that ranks a refined pose
Judge = Callable[[np.ndarray, np.ndarray, np.ndarray], Hypothesis]


def register_pair(
    fi: PreparedFragment, fj: PreparedFragment, cfg: PairSettings, rng: np.random.Generator, pair: tuple[np.ndarray, np.ndarray] | None = None,
    judge: Judge | None = None, seeds: Sequence[np.ndarray] = (),
) -> Hypothesis | None:
    """Best mating pose of fragment j against fragment i: over their fracture patch pairs, or,
    given ``pair`` (the samples of i that touch j, those of j that touch i), of that patch pair.
    ``judge`` ranks the refined poses (default: :func:`evaluate`). ``seeds``: poses of j in i's
    frame (the flow's) refined and judged beside the search's own starts, so a pose the coarse
    search misses still wins when it mates best."""
    if pair is None:
        target, source = np.flatnonzero(fi.fracture), np.flatnonzero(fj.fracture)
        candidates = [(p, q) for p in [target, *fi.patches] for q in [source, *fj.patches]]  # the whole regions first
        if cfg.patch_pairs == 1:
            candidates = candidates[:1]
        starts_per_pair = cfg.refine_top
    else:
        target, source = pair
        candidates, starts_per_pair = [pair], cfg.refine_top * cfg.patch_pairs
    if len(target) < 8 or len(source) < 8:
        return None
    spacing = max(fi.spacing, fj.spacing)
    tol, cap = cfg.tolerance * spacing, 6 * cfg.tolerance * spacing
    if judge is None:
        def judge(p: np.ndarray, q: np.ndarray, transform: np.ndarray) -> Hypothesis:
            return evaluate(fi, fj, p, q, transform, tol, cfg.penetration_weight)

    def polish(transform: np.ndarray) -> np.ndarray:
        """The full-density ICP of the whole regions."""
        return mating_icp(fj.points[source], fj.normals[source], fi.points[target], fi.normals[target], transform, 3 * spacing,
                          1.5 * spacing, cfg.icp_iterations, FINE_POINTS)

    lookup = fi.fracture_grid(spacing, cap) if pair is None else NearestGrid(fi.points[target], spacing, cap)
    coarse = []
    for index, (p, q) in enumerate(candidates):
        uniform = (cfg.region_rotations or cfg.random_rotations) if index == 0 else cfg.random_rotations
        rots = coarse_rotations(fj.normals[q].mean(0), -fi.normals[p].mean(0), cfg.twists, cfg.tilt_deg, uniform, rng)
        centre_p, centre_q = fi.points[p].mean(0), fj.points[q].mean(0)
        trans = centre_p - rots @ centre_q
        sub = rng.choice(q, size=min(cfg.subsample, len(q)), replace=False)
        costs, trans = coarse_costs(rots, trans, fj.points[sub], fj.normals[sub], lookup, fi.normals[target], cap)
        best = diverse(np.argsort(costs), rots, starts_per_pair * (REGION_STARTS if index == 0 else 1), DIVERSE_DEG)
        coarse.append((float(costs[best[0]]), p, q, [_matrix(rots[h], trans[h]) for h in best]))
    # the whole regions are always refined: a small patch fits somewhere on a large region at a
    # low cost, so patch pairs compete only among themselves
    coarse = coarse[:1] + sorted(coarse[1:], key=lambda c: c[0])
    rough: list[tuple[Hypothesis, np.ndarray, np.ndarray]] = []
    for _, p, q, starts in coarse[: cfg.patch_pairs]:
        for start in starts:
            refined = mating_icp(fj.points[q], fj.normals[q], fi.points[target], fi.normals[target], start, cap, 3 * spacing, cfg.icp_iterations)
            rough.append((judge(p, q, refined), p, q))
    for seed in seeds:
        refined = mating_icp(fj.points[source], fj.normals[source], fi.points[target], fi.normals[target], seed, cap, 3 * spacing,
                             cfg.icp_iterations)
        rough.append((replace(judge(target, source, refined), seeded=True), target, source))
    rough.sort(key=lambda r: -r[0].score)
    tried = [h for h, _, _ in rough[FINE_STARTS:]]
    tried += [replace(judge(p, q, polish(h.transform)), seeded=h.seeded) for h, p, q in rough[:FINE_STARTS]]
    best = max(tried, key=lambda h: h.score)
    turned = _twisted_rivals(fi, fj, best, target, source, cap, spacing, cfg, judge)
    tried += turned
    top = max(turned, key=lambda h: h.score, default=None)
    if top is not None and top.score > best.score:  # a turned pose fits better than every start
        tried.append(judge(target, source, polish(top.transform)))
        best = max(tried, key=lambda h: h.score)
    rivals = [h.score for h in tried if not same_pose(h.transform, best.transform, 10.0, 5 * tol)]
    best.margin = best.score - max(rivals) if rivals else best.score
    return best


def _twisted_rivals(
    fi: PreparedFragment, fj: PreparedFragment, best: Hypothesis, target: np.ndarray, source: np.ndarray, cap: float, spacing: float,
    cfg: PairSettings, judge: Judge,
) -> list[Hypothesis]:
    """The best pose turned by a quarter, half and three-quarter turn about the contact normal
    (through the contact centre), each refined: planar or symmetric cuts fit these as well, and
    a rival of nearly the same score means the pairing is ambiguous."""
    rot, t = best.transform[:3, :3], best.transform[:3, 3]
    moved, moved_n = fj.points[source] @ rot.T + t, fj.normals[source] @ rot.T
    centre, axis = moved.mean(0), moved_n.mean(0)
    if np.linalg.norm(axis) < 1e-6:
        return []
    axis = axis / np.linalg.norm(axis)
    out = []
    for angle in (0.5 * np.pi, np.pi, 1.5 * np.pi):
        turn = Rotation.from_rotvec(axis * angle).as_matrix()
        start = _matrix(turn @ rot, turn @ (t - centre) + centre)
        refined = mating_icp(fj.points[source], fj.normals[source], fi.points[target], fi.normals[target], start, cap, 2 * spacing, cfg.icp_iterations)
        out.append(judge(target, source, refined))
    return out


def same_pose(a: np.ndarray, b: np.ndarray, degrees: float, distance: float) -> bool:
    """Whether two rigid transforms differ by less than ``degrees`` and ``distance``."""
    angle = np.degrees(Rotation.from_matrix(a[:3, :3] @ b[:3, :3].T).magnitude())
    return bool(angle < degrees and np.linalg.norm(a[:3, 3] - b[:3, 3]) < distance)
