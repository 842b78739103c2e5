"""Per-object preprocessing: fragment set -> surface queries with labels -> packed batch.

Two stages so later epochs are cheap:

1. :func:`sample_object` (cached): dense surface samples per fragment, query allocation via an
   ``allocator`` component, farthest-point sampling of M_i queries with normals, fracture-region
   labels and the contact matrix, all computed once in the assembled frame.
2. :func:`pose_object` (every epoch): normalisation (anchor-centred, scale = radius of the sphere
   with the fragments' total area), optional global rotation, a random rigid pose per
   non-anchor fragment, optional fragment-order shuffling.

Frames: fragment i's *input frame* is ``q_in = R_in_i (p_own - c_i) / s`` with ``p_own`` its
own (file) frame; the assembled frame is the anchor's: for the anchor, ``q_gt = q_in``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from sare.batch import QueryBatch
from sare.data.fragments import Fragment, FragmentSet
from sare.errors import SareError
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
    areas: np.ndarray  # (K,)
    poses: np.ndarray | None  # (K, 4, 4) own -> assembled
    frac_label: list[np.ndarray]  # per fragment (M_i,) 0/1 (zeros when poses unknown)
    contact: np.ndarray  # (K, K)
    anchor: int
    tau: float
    mesh_area: float  # total mesh area, 0 if any fragment is a point cloud


@dataclass
class Sample:
    """One object ready for collation (normalised units, float32)."""

    name: str
    names: list[str]
    coord_in: np.ndarray
    normal_in: np.ndarray
    coord_gt: np.ndarray
    counts: np.ndarray  # (K,) queries per fragment
    dense_coord: np.ndarray
    dense_normal: np.ndarray
    dense_counts: np.ndarray
    anchor: int
    hard: np.ndarray  # (K,) bool
    known: np.ndarray  # (K,) bool
    frac_label: np.ndarray
    contact: np.ndarray
    scale: float
    input_rot: np.ndarray  # (K, 3, 3)   q_in = input_rot (p_own - input_center) / scale
    input_center: np.ndarray  # (K, 3)
    gt_rel: np.ndarray | None = None  # (K, 4, 4) normalised q_in -> q_gt
    meta: dict = field(default_factory=dict)


def _estimate_normals(points: np.ndarray) -> np.ndarray:
    from scipy.spatial import cKDTree

    k = min(16, len(points))
    _, idx = cKDTree(points).query(points, k=k)
    nbrs = points[idx] - points[idx].mean(1, keepdims=True)
    _, _, vt = np.linalg.svd(nbrs, full_matrices=False)
    normals = vt[:, -1]
    outward = np.sign(np.einsum("ij,ij->i", normals, points - points.mean(0)))
    return normals * np.where(outward == 0, 1, outward)[:, None]


def _fragment_area(frag: Fragment) -> float:
    if frag.is_mesh:
        v, f = frag.vertices, frag.faces
        return float(0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1).sum())
    return 0.0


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
    normals = frag.normals if frag.normals is not None else _estimate_normals(frag.vertices)
    return frag.vertices[idx], normals[idx]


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
) -> ObjectSamples:
    k = len(fs.fragments)
    if k < 2:
        raise SareError(f"{fs.name}: {k} fragment(s); reassembly needs at least 2")
    if max_parts is not None and k > max_parts:
        raise SareError(f"{fs.name}: {k} fragments exceed the configured maximum of {max_parts} (data.max_parts)")
    for frag in fs.fragments:
        _check_fragment(frag, fs.name)
    areas = np.array([_fragment_area(f) for f in fs.fragments])
    mesh_area = float(areas.sum()) if np.all(areas > 0) else 0.0
    if np.any(areas <= 0):  # point clouds: weigh by point count
        areas = np.where(areas > 0, areas, [len(f.vertices) for f in fs.fragments]).astype(np.float64)
    counts = np.asarray(allocator.allocate(areas.tolist(), budget))
    if np.any(counts < 1):
        raise SareError(f"{fs.name}: a budget of {budget} queries cannot give each of {k} fragments a query (raise data.queries)")
    dense, dense_n, qidx = [], [], []
    for frag, m in zip(fs.fragments, counts):
        pts, nrm = _sample_surface(frag, max(min_dense, dense_per_query * int(m)), rng)
        dense.append(pts)
        dense_n.append(nrm)
        qidx.append(farthest_point_sampling(pts, int(m), start=int(rng.integers(len(pts)))))
    anchor = int(np.argmax(counts))
    total = sum(len(d) for d in dense)
    tau = frac_tau if frac_tau is not None else float(np.sqrt(2 * areas.sum() / total + 1e-4))
    labels = [np.zeros(len(q), np.float32) for q in qidx]
    contact = np.zeros((k, k), np.float32)
    if fs.poses is not None:
        labels, contact = _structure_labels(fs.poses, dense, qidx, tau, contact_min_queries)
    return ObjectSamples(fs.name, [f.name for f in fs.fragments], dense, dense_n, qidx, areas, fs.poses, labels, contact, anchor, tau, mesh_area)


def _transform(pose: np.ndarray, pts: np.ndarray) -> np.ndarray:
    return pts @ pose[:3, :3].T + pose[:3, 3]


def _structure_labels(
    poses: np.ndarray, dense: list[np.ndarray], qidx: list[np.ndarray], tau: float, min_queries: int
) -> tuple[list[np.ndarray], np.ndarray]:
    """Fracture label: a query lies within ``tau`` of another fragment in the assembled frame.
    Contact: at least ``min_queries`` queries of either fragment are within ``tau`` of the other."""
    from scipy.spatial import cKDTree

    k = len(dense)
    assembled = [_transform(poses[i], dense[i]) for i in range(k)]
    trees = [cKDTree(a) for a in assembled]
    near = np.zeros((k, k), np.int64)
    labels = []
    for i in range(k):
        q = assembled[i][qidx[i]]
        label = np.zeros(len(q), bool)
        for j in range(k):
            if i == j:
                continue
            d, _ = trees[j].query(q, k=1, distance_upper_bound=tau)
            hit = d < tau
            near[i, j] = int(hit.sum())
            label |= hit
        labels.append(label.astype(np.float32))
    both = np.maximum(near, near.T)
    contact = (both >= min_queries).astype(np.float32)
    np.fill_diagonal(contact, 0)
    return labels, contact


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
    """Pose-invariant scale: radius of the sphere whose area is the fragments' total area."""
    if obj.mesh_area > 0:
        return float(np.sqrt(obj.mesh_area / (4 * np.pi)))
    return float(max(np.linalg.norm(d - d.mean(0), axis=1).max() for d in obj.dense))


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
    coord_in, normal_in, coord_gt, dense_c, dense_n, labels = [], [], [], [], [], []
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
        input_rot=rots[order],
        input_center=centers[order],
        gt_rel=gt_rel[order] if obj.poses is not None else None,
        meta={"order": order.tolist(), "tau": obj.tau, "anchor_center": anchor_center.tolist(), "global_rotation": r_global.tolist()},
    )


def own_frame_poses(sample: Sample, rot: np.ndarray, trans: np.ndarray) -> np.ndarray:
    """(K, 4, 4) maps from each fragment's own (file) frame to the assembled frame in dataset units,
    given normalised input->assembled poses ``rot`` (K, 3, 3), ``trans`` (K, 3)."""
    s, center = sample.scale, np.asarray(sample.meta["anchor_center"])
    r_global = np.asarray(sample.meta["global_rotation"])
    out = np.tile(np.eye(4), (len(rot), 1, 1))
    for i in range(len(rot)):
        r = r_global.T @ rot[i] @ sample.input_rot[i]
        out[i, :3, :3] = r
        out[i, :3, 3] = -r @ sample.input_center[i] + s * (r_global.T @ trans[i]) + center
    return out


def own_frame_points(sample: Sample) -> list[np.ndarray]:
    """Dense samples of each fragment back in its own (file) frame, dataset units."""
    ends = np.cumsum(sample.dense_counts)
    out = []
    for i, (a, e) in enumerate(zip(ends - sample.dense_counts, ends)):
        out.append(sample.dense_coord[a:e].astype(np.float64) @ sample.input_rot[i] * sample.scale + sample.input_center[i])
    return out


def collate(samples: list[Sample]) -> QueryBatch:
    """Pack samples into one flat :class:`QueryBatch`."""
    f32 = lambda xs: torch.from_numpy(np.concatenate(xs).astype(np.float32))  # noqa: E731
    counts = torch.from_numpy(np.concatenate([s.counts for s in samples])).long()
    dense_counts = torch.from_numpy(np.concatenate([s.dense_counts for s in samples])).long()
    ks = [len(s.counts) for s in samples]
    kmax = max(ks)
    contact = torch.zeros(len(samples), kmax, kmax)
    for b, s in enumerate(samples):
        contact[b, : ks[b], : ks[b]] = torch.from_numpy(s.contact)
    anchor = torch.zeros(sum(ks), dtype=torch.bool)
    starts = np.cumsum([0, *ks[:-1]])
    anchor[torch.as_tensor(starts + np.array([s.anchor for s in samples]))] = True
    return QueryBatch(
        coord_in=f32([s.coord_in for s in samples]),
        normal_in=f32([s.normal_in for s in samples]),
        coord_gt=f32([s.coord_gt for s in samples]),
        part=torch.repeat_interleave(torch.arange(counts.numel()), counts),
        offset_obj=torch.cumsum(torch.tensor([int(s.counts.sum()) for s in samples]), 0),
        offset_part=torch.cumsum(counts, 0),
        part_obj=torch.repeat_interleave(torch.arange(len(samples)), torch.tensor(ks)),
        part_local=torch.cat([torch.arange(k) for k in ks]),
        anchor=anchor,
        known=torch.from_numpy(np.concatenate([s.known for s in samples])),
        hard=torch.from_numpy(np.concatenate([s.hard for s in samples])),
        frac_label=f32([s.frac_label for s in samples]),
        contact=contact,
        num_parts=torch.tensor(ks),
        scale=torch.tensor([s.scale for s in samples], dtype=torch.float32),
        dense_coord=f32([s.dense_coord for s in samples]),
        dense_normal=f32([s.dense_normal for s in samples]),
        offset_dense=torch.cumsum(dense_counts, 0),
    )
