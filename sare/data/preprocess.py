"""Per-object preprocessing: fragment set -> surface queries with labels -> packed batch.

Two stages so later epochs are cheap:

1. :func:`sample_object` (cached): dense surface samples per fragment, query allocation via an
   ``allocator`` component, farthest-point sampling of M_i queries with normals, fracture-region
   labels and the contact matrix, all computed once in the assembled frame.
2. :func:`pose_object` (every epoch): normalisation (anchor-centred, scale = radius of the sphere
   with the fragments' total area), optional global rotation, a random rigid pose per
   non-anchor fragment, optional fragment-order shuffling.

Areas are surface areas for meshes and point clouds alike (a point cloud's is estimated from its
point density, :func:`fragment_area`), never point counts, so one rule picks the anchor (the
largest area) and the scale for meshes, point clouds and mixed sets. The *evaluation points*
(:func:`evaluation_points`) are a separate fixed sample per object that the metrics use.

Frames: fragment i's *input frame* is ``q_in = R_in_i (p_own - c_i) / s`` with ``p_own`` its
own (file) frame; the assembled frame is the anchor's: for the anchor, ``q_gt = q_in``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sare.data.sample import Sample
from sare.errors import SareError
from sare.fragments import Fragment, FragmentSet
from sare.geometry.rotations import axis_angle_matrix, random_rotation
from sare.interfaces import Allocator


@dataclass
class ObjectSamples:
    """Geometry sampled once per object (own frames, dataset units)."""

    name: str
    names: list[str]
    dense: list[np.ndarray]  # per fragment (S_i, 3), own frame
    dense_normal: list[np.ndarray]
    query_idx: list[np.ndarray]  # indices into dense[i]
    areas: np.ndarray  # (K,) surface areas (estimated for point clouds), dataset units²
    poses: np.ndarray | None  # (K, 4, 4) own -> assembled
    frac_label: list[np.ndarray]  # per fragment (M_i,) 0/1 (zeros when poses unknown)
    contact: np.ndarray  # (K, K)
    anchor: int  # the largest-area fragment
    tau: float
    eval_points: list[np.ndarray] | None = None  # per fragment, own frame (see evaluation_points)
    partner: list[np.ndarray] | None = None  # per fragment (M_i,) nearest touching fragment, -1 none


#: largest |normal · direction| of a neighbour through which orientation propagates (about 15°)
TANGENT_SLOPE = 0.25


def estimate_normals(points: np.ndarray, k: int = 12) -> np.ndarray:
    """Unit normals of a point cloud, consistently oriented (Hoppe et al. 1992).

    Each normal is the least-variance axis of its ``k`` nearest neighbours. Orientation is
    propagated along a minimum spanning tree of the neighbour graph weighted by
    ``1 - |n_i · n_j|`` (it travels along smooth surface first), leaving out edges that climb
    off the tangent plane (``TANGENT_SLOPE``), so it does not jump across a thin wall. Each
    connected piece's sign is then set by a vote of its convex-hull points, whose normals face
    away from the centroid: right on concave pieces (bowls), where the per-point centroid rule
    flips the inner side. Walls thinner than the point spacing cannot be resolved from points
    alone; normals in the file are used when present. scipy's ``csgraph`` does the graph work
    (Open3D's ``orient_normals_consistent_tangent_plane`` is the same method, but Open3D is too
    heavy a dependency).
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import breadth_first_order, connected_components, minimum_spanning_tree
    from scipy.spatial import cKDTree

    points = np.asarray(points, dtype=np.float64)
    n = len(points)
    k = max(2, min(k, n - 1))
    _, idx = cKDTree(points).query(points, k=k + 1)
    nbrs = points[idx] - points[idx].mean(1, keepdims=True)
    _, _, vt = np.linalg.svd(nbrs, full_matrices=False)
    normals = vt[:, -1].copy()
    rows = np.repeat(np.arange(n), k)
    cols = idx[:, 1:].ravel()
    step = points[cols] - points[rows]
    step /= np.maximum(np.linalg.norm(step, axis=1, keepdims=True), 1e-300)
    off_plane = np.maximum(np.abs(np.einsum("ij,ij->i", normals[rows], step)), np.abs(np.einsum("ij,ij->i", normals[cols], step)))
    keep = off_plane < TANGENT_SLOPE  # no jumps across a thin wall: neighbours there lie along the normal
    rows, cols = rows[keep], cols[keep]
    weight = 1.0 - np.abs(np.einsum("ij,ij->i", normals[rows], normals[cols])) + 1e-9
    graph = coo_matrix((weight, (rows, cols)), shape=(n, n)).tocsr()
    graph = graph.maximum(graph.T)
    tree = minimum_spanning_tree(graph)
    tree = tree + tree.T
    centre = points.mean(0)
    outward = points - centre
    on_hull = np.zeros(n, bool)
    on_hull[_hull_points(points)] = True
    count, component = connected_components(tree, directed=False)
    by_component = np.split(np.argsort(component, kind="stable"), np.cumsum(np.bincount(component, minlength=count))[:-1])
    for members in by_component:  # each connected piece: propagate, then let its hull points vote
        if len(members) > 1:
            order, parent = breadth_first_order(tree, int(members[0]), directed=False)
            for node in order[1:]:
                if normals[node] @ normals[parent[node]] < 0:
                    normals[node] = -normals[node]
        voters = members[on_hull[members]] if on_hull[members].any() else members
        if np.einsum("ij,ij->i", normals[voters], outward[voters]).sum() < 0:
            normals[members] = -normals[members]
    return normals


def _hull_points(points: np.ndarray) -> np.ndarray:
    """Indices of the convex-hull vertices (where "away from the centroid" is surely outward)."""
    from scipy.spatial import ConvexHull, QhullError

    try:
        return ConvexHull(points).vertices
    except (QhullError, ValueError):  # flat or degenerate sets
        return np.arange(len(points))


def fragment_area(frag: Fragment, k: int = 6, search: int = 16) -> float:
    """Surface area (dataset units²): exact for a mesh; for a point cloud the density estimate
    ``Σ_i π r_i² / k``, ``r_i`` the distance from point i to its k-th neighbour *on the same side
    of the surface* (among its ``search`` nearest, those whose oriented normal agrees with its
    own), so the far wall of a thin shell does not count as density."""
    v = np.asarray(frag.vertices, dtype=np.float64)
    if frag.is_mesh:
        f = frag.faces
        return float(0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1).sum())
    from scipy.spatial import cKDTree

    unique, first = np.unique(v, axis=0, return_index=True)
    if len(unique) < 3:
        return 0.0
    normals = frag.normals[first] if frag.normals is not None else estimate_normals(unique)
    search = min(search, len(unique) - 1)
    dist, idx = cKDTree(unique).query(unique, k=search + 1)
    same = np.einsum("nj,nkj->nk", normals, normals[idx[:, 1:]]) > 0
    rank = np.cumsum(same, axis=1)  # same-side neighbours up to each candidate
    have = np.minimum(rank[:, -1], k)
    pick = np.argmax(rank >= np.maximum(have, 1)[:, None], axis=1)
    r = dist[np.arange(len(unique)), 1 + pick]
    return float(np.pi * np.sum(r**2 / np.maximum(have, 1)))


def _sample_surface(frag: Fragment, count: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    if frag.is_mesh:
        v, f = frag.vertices, frag.faces
        cross = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
        area = np.linalg.norm(cross, axis=1)
        face = rng.choice(len(f), size=count, p=area / area.sum())
        r1, r2 = rng.random(count), rng.random(count)
        s = np.sqrt(r1)
        bary = np.stack([1 - s, s * (1 - r2), s * r2], 1)
        pts = np.einsum("nk,nkj->nj", bary, v[f[face]])
        normals = cross[face] / np.maximum(area[face], 1e-20)[:, None]
        return pts, normals
    idx = rng.choice(len(frag.vertices), size=count, replace=count > len(frag.vertices))
    normals = frag.normals if frag.normals is not None else estimate_normals(frag.vertices)
    return frag.vertices[idx], normals[idx]


#: RPF's fracture threshold for point-cloud objects, in its normalised units (max |coordinate| = 1)
RPF_POINT_CLOUD_TAU = 0.05
#: RPF's points per object, the N of its fracture threshold
RPF_POINTS = 5000
#: seed of the RPF-density surface samples the labels are measured against
LABEL_SEED = 5003
#: RPF / GARF: each fragment's minimum share of the evaluation points
EVAL_MIN_PER_PART = 20


def allocate_by_area(areas: np.ndarray, total: int, min_per_part: int = EVAL_MIN_PER_PART) -> np.ndarray:
    """RPF / GARF allocation: ``min_per_part + floor((total - min_per_part·K) · a_i / Σa)``, the
    remainder to the fragment with the most points."""
    areas = np.asarray(areas, dtype=np.float64)
    base = min(min_per_part, total // len(areas))
    counts = base + np.floor((total - base * len(areas)) * areas / areas.sum()).astype(np.int64)
    counts[np.argmax(counts)] += total - int(counts.sum())
    return counts


def evaluation_points(fragments: list[Fragment], areas: np.ndarray, total: int, seed: int = 0) -> list[np.ndarray]:
    """The fixed point set an object is scored on (GARF: about 5000 area-weighted surface samples
    per object): ``total`` points split by :func:`allocate_by_area`, fragment i drawn uniformly
    over its surface (point clouds: from its points, without replacement while they last) from its
    own stream ``(seed, i)``, so it depends on neither the model's queries nor its allocator."""
    counts = allocate_by_area(areas, total)
    out = []
    for i, (frag, count) in enumerate(zip(fragments, counts)):
        rng = np.random.default_rng(np.random.SeedSequence([seed, 7919, i]))
        if frag.is_mesh:
            pts, _ = _sample_surface(frag, int(count), rng)
        else:
            pts = frag.vertices[rng.choice(len(frag.vertices), size=int(count), replace=count > len(frag.vertices))]
        out.append(np.asarray(pts, dtype=np.float64))
    return out


def fracture_tau(fragments: list[Fragment], areas: np.ndarray, assembled: list[np.ndarray]) -> float:
    """RPF's fracture/contact distance ``sqrt(2 A / N + 1e-4)`` with A the total area and N RPF's
    5000 points per object (about √2 spacings of those points), whatever the model samples, so
    the labels do not change with the query or dense-sample budget; for meshes and point clouds
    alike (a point cloud's area from :func:`fragment_area`, never its point count). An object with
    a point-cloud fragment also gets at least RPF's point-cloud threshold, 0.05 in its normalised
    units (0.05 · max |coordinate| of the centred assembly), as RPF does."""
    tau = float(np.sqrt(2 * areas.sum() / RPF_POINTS + 1e-4))
    if all(f.is_mesh for f in fragments):
        return tau
    pts = np.concatenate(assembled)
    return max(tau, float(RPF_POINT_CLOUD_TAU * np.abs(pts - pts.mean(0)).max()))


def farthest_point_sampling(points: np.ndarray, count: int, start: int = 0) -> np.ndarray:
    """Indices of ``count`` farthest-point samples (compiled ``fpsample``, see benchmarks/)."""
    import fpsample

    if count >= len(points):
        return np.arange(len(points))
    if count <= 1:
        return np.array([start])
    return np.asarray(fpsample.bucket_fps_kdline_sampling(points.astype(np.float32), count, h=5, start_idx=start), dtype=np.int64)


def _check_fragment(frag: Fragment, where: str) -> None:
    if len(frag.vertices) < 3:
        raise SareError(f"{where}: fragment '{frag.name}' has {len(frag.vertices)} points; at least 3 are needed")
    if not np.all(np.isfinite(frag.vertices)):
        raise SareError(f"{where}: fragment '{frag.name}' has NaN/inf vertices; clean the file")


def sample_object(
    fs: FragmentSet,
    allocator: Allocator,
    budget: int,
    rng: np.random.Generator,
    dense_per_query: int = 4,
    min_dense: int = 64,
    frac_tau: float | None = None,
    contact_min_queries: int = 3,
    max_parts: int | None = None,
    eval_points: int = 0,
    eval_seed: int = 0,
) -> ObjectSamples:
    """Sample one object's geometry once; ``eval_points > 0`` also draws its evaluation points
    (:func:`evaluation_points` with ``eval_seed``)."""
    k = len(fs.fragments)
    if k < 2:
        raise SareError(f"{fs.name}: {k} fragment(s); reassembly needs at least 2")
    if max_parts is not None and k > max_parts:
        raise SareError(f"{fs.name}: {k} fragments exceed the configured maximum of {max_parts} (data.max_parts)")
    for frag in fs.fragments:
        _check_fragment(frag, fs.name)
    areas = np.array([fragment_area(f) for f in fs.fragments])
    if not np.all(np.isfinite(areas)) or areas.sum() <= 0:
        raise SareError(f"{fs.name}: the fragments have no surface area (degenerate faces or coincident points)")
    counts = np.asarray(allocator.allocate(areas.tolist(), budget))
    if np.any(counts < 1):
        raise SareError(f"{fs.name}: a budget of {budget} queries cannot give each of {k} fragments a query (raise data.queries)")
    dense, dense_n, qidx = [], [], []
    for frag, m in zip(fs.fragments, counts):
        pts, nrm = _sample_surface(frag, max(min_dense, dense_per_query * int(m)), rng)
        dense.append(pts)
        dense_n.append(nrm)
        qidx.append(farthest_point_sampling(pts, int(m), start=int(rng.integers(len(pts)))))
    anchor = int(np.argmax(areas))
    poses = fs.poses if fs.poses is not None else np.tile(np.eye(4), (k, 1, 1))
    tau = frac_tau if frac_tau is not None else fracture_tau(fs.fragments, areas, [_transform(T, d) for T, d in zip(poses, dense)])
    labels = [np.zeros(len(q), np.float32) for q in qidx]
    partner = [np.full(len(q), -1, np.int64) for q in qidx]
    contact = np.zeros((k, k), np.float32)
    if fs.poses is not None:
        # each fragment's surface at RPF's density at least, so the labels do not thin out with the budget
        extra = evaluation_points(fs.fragments, areas, RPF_POINTS, LABEL_SEED)
        reference = [np.concatenate([d, e]) for d, e in zip(dense, extra)]
        labels, partner, contact = _structure_labels(fs.poses, dense, qidx, tau, contact_min_queries, reference)
    evaluation = evaluation_points(fs.fragments, areas, eval_points, eval_seed) if eval_points > 0 else None
    return ObjectSamples(fs.name, [f.name for f in fs.fragments], dense, dense_n, qidx, areas, fs.poses, labels, contact, anchor, tau, evaluation,
                         partner)


def _transform(pose: np.ndarray, pts: np.ndarray) -> np.ndarray:
    return pts @ pose[:3, :3].T + pose[:3, 3]


def _structure_labels(
    poses: np.ndarray, dense: list[np.ndarray], qidx: list[np.ndarray], tau: float, min_queries: int, reference: list[np.ndarray]
) -> tuple[list[np.ndarray], list[np.ndarray], np.ndarray]:
    """Fracture label: a query lies within ``tau`` of another fragment (its ``reference``
    samples) in the assembled frame. Partner: the nearest such fragment (-1 for none). Contact:
    at least ``min_queries`` queries of either fragment are within ``tau`` of the other."""
    from scipy.spatial import cKDTree

    k = len(dense)
    assembled = [_transform(poses[i], dense[i]) for i in range(k)]
    trees = [cKDTree(_transform(poses[j], reference[j])) for j in range(k)]
    near = np.zeros((k, k), np.int64)
    labels, partners = [], []
    for i in range(k):
        q = assembled[i][qidx[i]]
        dist = np.full((len(q), k), np.inf)
        for j in range(k):
            if i != j:
                dist[:, j] = trees[j].query(q, k=1, distance_upper_bound=tau)[0]
        hit = dist < tau
        near[i] = hit.sum(0)
        labels.append(hit.any(1).astype(np.float32))
        partners.append(np.where(hit.any(1), dist.argmin(1), -1))
    both = np.maximum(near, near.T)
    contact = (both >= min_queries).astype(np.float32)
    np.fill_diagonal(contact, 0)
    return labels, partners, contact


def pca_frame(points: np.ndarray) -> np.ndarray:
    """Rotation whose rows are the principal axes of ``points`` (largest variance first), signs
    fixed by the third moment along each axis, det = +1: a frame determined by the shape alone,
    so ``pca_frame(points @ R.T) @ R == pca_frame(points)`` for any rotation R (up to degeneracy)."""
    centred = points - points.mean(0)
    _, vecs = np.linalg.eigh(centred.T @ centred)
    axes = vecs[:, ::-1].T.copy()
    for k in range(2):
        skew = np.mean((centred @ axes[k]) ** 3)
        if skew < 0:
            axes[k] = -axes[k]
    axes[2] = np.cross(axes[0], axes[1])
    return axes


def object_scale(obj: ObjectSamples) -> float:
    """Pose-invariant scale: radius of the sphere whose area is the fragments' total area (meshes
    and point clouds alike, see :func:`fragment_area`)."""
    return float(np.sqrt(obj.areas.sum() / (4 * np.pi)))


AXES = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}


def _global_rotation(rng: np.random.Generator, axis: str | None) -> np.ndarray:
    if axis is None:
        return random_rotation(rng)
    if axis not in AXES:
        raise ValueError(f"rotation axis must be one of x, y, z or None, got '{axis}'")
    return axis_angle_matrix(np.array(AXES[axis]), float(rng.uniform(0.0, 360.0)))


#: values of ``data.canonical``
CANONICAL = ("none", "pca", "pca_parts")


def pose_object(
    obj: ObjectSamples,
    rng: np.random.Generator,
    global_rotation: bool = False,
    rotate_parts: bool = True,
    shuffle: bool = False,
    fixed: tuple[int, ...] = (),
    canonical: str = "none",
    rotation_axis: str | None = None,
) -> Sample:
    """Normalise and pose one object. ``fixed`` fragments (and the anchor) keep their supplied pose.

    ``global_rotation`` turns the whole object by a random rotation (about ``rotation_axis`` only,
    "x"/"y"/"z", when given: upright objects stay upright). ``rotate_parts=False`` presents every
    free fragment in its true orientation in the assembled frame, only displaced (centred).

    ``canonical="pca"`` expresses every fragment in its own principal-axes frame (and the assembled
    frame in the anchor's), which makes the inputs invariant to how fragments arrive rotated;
    random rotations then only matter through degenerate (near-symmetric) fragments.
    ``canonical="pca_parts"`` does so for the free fragments only: the anchor keeps its supplied
    orientation, so the assembled frame stays the object's own (upright objects stay upright).
    """
    if canonical not in CANONICAL:
        raise ValueError(f"canonical must be one of {', '.join(CANONICAL)}, got '{canonical}'")
    k = len(obj.dense)
    order = rng.permutation(k) if shuffle else np.arange(k)
    scale = object_scale(obj)
    poses = obj.poses if obj.poses is not None else np.tile(np.eye(4), (k, 1, 1))
    anchor_points = _transform(poses[obj.anchor], obj.dense[obj.anchor])
    anchor_center = anchor_points.mean(0)
    if canonical == "pca":
        r_global = pca_frame(anchor_points)
    else:
        r_global = _global_rotation(rng, rotation_axis) if global_rotation else np.eye(3)
    pinned = {obj.anchor, *fixed}
    rots, centers, gt_rel = np.zeros((k, 3, 3)), np.zeros((k, 3)), np.zeros((k, 4, 4))
    for i in range(k):
        r_i, t_i = poses[i][:3, :3], poses[i][:3, 3]
        if i in pinned:  # input frame = assembled frame
            rots[i] = r_global @ r_i
            centers[i] = r_i.T @ (anchor_center - t_i)
        else:
            if canonical in ("pca", "pca_parts"):
                rots[i] = pca_frame(obj.dense[i])
            else:
                rots[i] = random_rotation(rng) if rotate_parts else r_global @ r_i
            centers[i] = obj.dense[i].mean(0)
        rel = np.eye(4)
        rel[:3, :3] = r_global @ r_i @ rots[i].T
        rel[:3, 3] = r_global @ (r_i @ centers[i] + t_i - anchor_center) / scale
        gt_rel[i] = rel
    coord_in, normal_in, coord_gt, dense_c, dense_n, labels, partners = [], [], [], [], [], [], []
    position = np.argsort(order)  # fragment i's index in the sample's order
    for i in order:
        pts = (obj.dense[i] - centers[i]) @ rots[i].T / scale
        nrm = obj.dense_normal[i] @ rots[i].T
        q = obj.query_idx[i]
        coord_in.append(pts[q])
        normal_in.append(nrm[q])
        coord_gt.append(_transform(gt_rel[i], pts[q]))
        dense_c.append(pts)
        dense_n.append(nrm)
        labels.append(obj.frac_label[i])
        own = obj.partner[i] if obj.partner is not None else np.full(len(q), -1)
        partners.append(np.where(own >= 0, position[np.maximum(own, 0)], -1))
    hard = np.array([i in pinned for i in order])
    cat = lambda xs: np.concatenate(xs).astype(np.float32)  # noqa: E731
    return Sample(
        name=obj.name,
        names=[obj.names[i] for i in order],
        coord_in=cat(coord_in),
        normal_in=cat(normal_in),
        coord_gt=cat(coord_gt) if obj.poses is not None else cat(coord_in) * hard.repeat([len(obj.query_idx[i]) for i in order])[:, None],
        counts=np.array([len(obj.query_idx[i]) for i in order]),
        dense_coord=cat(dense_c),
        dense_normal=cat(dense_n),
        dense_counts=np.array([len(obj.dense[i]) for i in order]),
        anchor=int(np.where(order == obj.anchor)[0][0]),
        hard=hard,
        known=hard.copy(),
        frac_label=cat(labels),
        contact=obj.contact[np.ix_(order, order)],
        scale=scale,
        partner=np.concatenate(partners).astype(np.int64),
        input_rot=rots[order],
        input_center=centers[order],
        gt_rel=gt_rel[order] if obj.poses is not None else None,
        eval_points=[obj.eval_points[i] for i in order] if obj.eval_points is not None else None,
        gt_poses=obj.poses[order] if obj.poses is not None else None,
        anchor_center=anchor_center,
        global_rotation=r_global,
    )
