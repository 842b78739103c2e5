"""What a registrar is given: dense surface samples of each fragment in its input frame, and
per-sample fracture probabilities (from the fracture head's queries, or from ground truth).

Samples are drawn from the fragments' own meshes (thousands per fragment, independent of the
model's query budget: narrow fracture strips get too few queries) and mapped into the input
frames exactly as :func:`sare.data.preprocess.pose_object` maps the queries.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from sare.data.preprocess import estimate_normals
from sare.data.sample import Sample
from sare.fragments import Fragment, FragmentSet
from sare.geometry.facets import facet_defect, facet_roughness
from sare.interfaces import SurfacePoints
from sare.settings import FacetPrior

#: ``field(fragment, points (n, 3) in its input frame) -> (n,)`` fracture probabilities
ProbabilityField = Callable[[int, np.ndarray], np.ndarray]
#: ``field(fragment i, points (n, 3)) -> (n, K)``: probability that a point touches fragment j
PartnerField = Callable[[int, np.ndarray], np.ndarray]

#: RNG stream id of the registration samples (kept apart from training / evaluation streams)
REGISTRATION_STREAM = 7
#: oracle fracture band (normalised units): a sample within it of another fragment is fracture
ORACLE_BAND = 0.03


def own_frame_samples(frag: Fragment, count: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``count`` area-uniform samples with outward normals (meshes), or a subsample (point clouds;
    normals estimated as preprocessing estimates them when the file has none)."""
    if frag.is_mesh:
        mesh = trimesh.Trimesh(frag.vertices, frag.faces, process=False)
        points, face = trimesh.sample.sample_surface(mesh, count, seed=rng)
        return np.asarray(points), mesh.face_normals[face]
    idx = rng.choice(len(frag.vertices), size=min(count, len(frag.vertices)), replace=False)
    normals = frag.normals if frag.normals is not None else estimate_normals(frag.vertices)
    return frag.vertices[idx], normals[idx]


def input_frame_surfaces(fs: FragmentSet, sample: Sample, count: int, rng: np.random.Generator) -> list[SurfacePoints]:
    """Dense samples of every fragment of ``sample`` (in its fragment order), input frames."""
    by_name = {f.name: f for f in fs.fragments}
    out = []
    for i, name in enumerate(sample.names):
        points, normals = own_frame_samples(by_name[name], count, rng)
        rot = sample.input_rot[i]
        out.append(SurfacePoints((points - sample.input_center[i]) @ rot.T / sample.scale, normals @ rot.T))
    return out


def densify(
    fs: FragmentSet, sample: Sample, surfaces: list[SurfacePoints], probability: ProbabilityField, count: int, rng: np.random.Generator
) -> tuple[list[SurfacePoints], list[np.ndarray]]:
    """Add ``count`` samples per mesh fragment on its likely fracture faces (area x probability of
    the face centre), so narrow fracture strips carry enough points; returns the surfaces and the
    probability of every sample."""
    by_name = {f.name: f for f in fs.fragments}
    out, probs = [], []
    for i, (name, surf) in enumerate(zip(sample.names, surfaces)):
        frag = by_name[name]
        prob = probability(i, surf.points)
        if frag.is_mesh and count > 0:
            rot, centre = sample.input_rot[i], sample.input_center[i]
            verts = (frag.vertices - centre) @ rot.T / sample.scale
            tri = verts[frag.faces]
            cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
            weight = np.linalg.norm(cross, axis=1) * probability(i, tri.mean(1))
            if weight.sum() > 0:
                face = rng.choice(len(tri), size=count, p=weight / weight.sum())
                r1, r2 = np.sqrt(rng.random(count)), rng.random(count)
                bary = np.stack([1 - r1, r1 * (1 - r2), r1 * r2], 1)
                extra = np.einsum("nk,nkj->nj", bary, tri[face])
                normal = cross[face] / np.maximum(np.linalg.norm(cross[face], axis=1, keepdims=True), 1e-20)
                surf = SurfacePoints(np.concatenate([surf.points, extra]), np.concatenate([surf.normals, normal]))
                prob = np.concatenate([prob, probability(i, extra)])
        out.append(surf)
        probs.append(prob)
    return out, probs


def facet_probability(vertices: np.ndarray, faces: np.ndarray, prior: FacetPrior) -> np.ndarray:
    """(F,) probability that each face is fracture surface, by ``prior.cue``."""
    out = np.ones(len(faces))
    if prior.cue in ("roughness", "both"):
        out = np.minimum(out, _sigmoid((facet_roughness(vertices, faces, prior.rings) - prior.threshold_deg) / prior.width_deg))
    if prior.cue in ("defect", "both"):
        out = np.minimum(out, _sigmoid((facet_defect(vertices, faces, prior.rings) - prior.defect_deg) / prior.defect_width_deg))
    return out


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-x))


def facet_field(fs: FragmentSet, sample: Sample, prior: FacetPrior, heads: ProbabilityField) -> ProbabilityField:
    """``heads`` with ``prior`` laid over it on mesh pieces: a point takes the facet-roughness
    probability of its nearest face (its centre in the input frame), alone (``replace``) or the
    larger of it and the heads' (``max``); point-cloud pieces keep the heads' probability."""
    by_name = {f.name: f for f in fs.fragments}
    faces: dict[int, tuple[cKDTree, np.ndarray]] = {}
    for i, name in enumerate(sample.names):
        frag = by_name[name]
        if frag.is_mesh:
            centres = (frag.vertices[frag.faces].mean(1) - sample.input_center[i]) @ sample.input_rot[i].T / sample.scale
            faces[i] = (cKDTree(centres), facet_probability(frag.vertices, frag.faces, prior))

    def field(i: int, points: np.ndarray) -> np.ndarray:
        if i not in faces:
            return heads(i, points)
        tree, prob = faces[i]
        mine = prob[tree.query(points)[1]]
        return mine if prior.combine == "replace" else np.maximum(mine, heads(i, points))

    return field


def split_queries(sample: Sample, values: np.ndarray) -> list[np.ndarray]:
    """Per-fragment slices of a per-query array of ``sample``."""
    ends = np.cumsum(sample.counts)
    return [values[a:e] for a, e in zip(ends - sample.counts, ends)]


def nearest_field(coords: list[np.ndarray], values: list[np.ndarray], k: int = 1) -> Callable[[int, np.ndarray], np.ndarray]:
    """A point of fragment i takes the value of its nearest point in ``coords[i]`` (``values[i]``:
    one per point); with ``k`` > 1, the sum of the values of its ``k`` nearest."""
    trees = [cKDTree(c) for c in coords]

    def field(i: int, points: np.ndarray) -> np.ndarray:
        if k == 1:
            return values[i][trees[i].query(points)[1]]
        idx = trees[i].query(points, k=min(k, len(coords[i])))[1].reshape(len(points), -1)
        return values[i][idx].sum(1)

    return field


def nearest_query(sample: Sample, per_query: np.ndarray) -> Callable[[int, np.ndarray], np.ndarray]:
    """A point takes the value (a fracture probability, or a row of K partner probabilities) of
    its fragment's nearest query (input frame)."""
    return nearest_field(split_queries(sample, sample.coord_in), split_queries(sample, np.asarray(per_query)))


def pooled_query(sample: Sample, per_query: np.ndarray, k: int) -> Callable[[int, np.ndarray], np.ndarray]:
    """A point takes the sum of the rows of its fragment's ``k`` nearest queries (partner rows
    summing to each query's fracture probability, so fracture-like queries weigh most)."""
    return nearest_field(split_queries(sample, sample.coord_in), split_queries(sample, np.asarray(per_query)), k)


def blend(first: ProbabilityField, second: ProbabilityField, weight: float) -> ProbabilityField:
    """``(1 - weight) * first + weight * second``: two opinions of where the fracture surfaces are
    (``first`` alone at weight 0, without evaluating ``second``)."""
    if weight == 0.0:
        return first

    def field(i: int, points: np.ndarray) -> np.ndarray:
        return (1.0 - weight) * first(i, points) + weight * second(i, points)

    return field


def with_fracture(partner: PartnerField, fracture: ProbabilityField) -> PartnerField:
    """``partner``'s rows rescaled to sum to ``fracture``: which neighbour a point touches from one
    field, whether it is fracture surface at all from another."""

    def field(i: int, points: np.ndarray) -> np.ndarray:
        rows = partner(i, points)
        return rows / np.maximum(rows.sum(1, keepdims=True), 1e-12) * fracture(i, points)[:, None]

    return field


def oracle_partner(sample: Sample, surfaces: list[SurfacePoints], band: float) -> PartnerField:
    """Ground-truth partners: a point touches the nearest other fragment whose samples lie within
    ``band`` (normalised units) of it in the assembled frame (one-hot rows; zero rows elsewhere)."""
    if sample.gt_rel is None:
        raise ValueError(f"{sample.name}: oracle labels need ground-truth poses")
    gt = sample.gt_rel
    trees = [cKDTree(s.points @ gt[i, :3, :3].T + gt[i, :3, 3]) for i, s in enumerate(surfaces)]

    def field(i: int, points: np.ndarray) -> np.ndarray:
        placed = points @ gt[i, :3, :3].T + gt[i, :3, 3]
        dist = np.full((len(points), len(trees)), np.inf)
        for j, tree in enumerate(trees):
            if j != i:
                dist[:, j] = tree.query(placed, distance_upper_bound=band)[0]
        out = np.zeros_like(dist)
        hit = np.isfinite(dist).any(1)
        out[np.flatnonzero(hit), dist[hit].argmin(1)] = 1.0
        return out

    return field


def oracle_probability(sample: Sample, surfaces: list[SurfacePoints], band: float) -> ProbabilityField:
    """Ground-truth fracture labels: a point is fracture if it lies within ``band`` (normalised
    units) of another fragment's samples in the assembled frame."""
    return fracture_of(oracle_partner(sample, surfaces, band))


def fracture_of(partner: PartnerField) -> ProbabilityField:
    """Fracture probability of a partner field: the chance of touching any other fragment."""
    return lambda i, points: np.clip(partner(i, points).sum(1), 0.0, 1.0)


def constant_probability(value: float = 1.0) -> ProbabilityField:
    """No learned structure: every point is equally likely fracture surface."""
    return lambda i, points: np.full(len(points), value)
