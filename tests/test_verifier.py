"""The `voxel` verifier on hand-built mating box slabs: mating pairs kept, pushed-in or separated
pairs rejected, components become stable subassemblies."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh
from sare_verifiers.voxel import VoxelVerifier, candidate_edges

from sare.batch import QueryBatch, offsets_from_counts
from sare.geometry import voxels
from sare.geometry.rotations import axis_angle_matrix, random_rotation
from sare.interfaces import stable_mask
from sare.plugins import load_plugins

# three slabs of the box [-0.45, 0.45] x [-0.3, 0.3] x [-0.3, 0.3], cut at x = -0.15 and x = 0.15
CUTS = (-0.45, -0.15, 0.15, 0.45)
DENSITY = 8000  # surface samples per unit area (≈ 20 per 0.05 voxel face)


def slab(idx: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Surface samples, outward normals and fracture labels of slab ``idx`` (assembled frame)."""
    lo, hi = CUTS[idx], CUTS[idx + 1]
    box = trimesh.creation.box(extents=(hi - lo, 0.6, 0.6))
    box.apply_translation(((lo + hi) / 2, 0, 0))
    pts, face = trimesh.sample.sample_surface(box, int(box.area * DENSITY), seed=int(rng.integers(1 << 30)))
    normals = box.face_normals[face]
    cut_faces = [x for x in (lo, hi) if -0.45 < x < 0.45]
    frac = np.zeros(len(pts), dtype=bool)
    for x in cut_faces:
        frac |= np.abs(pts[:, 0] - x) < 1e-9
    return pts, normals, frac


def make_batch(objects, rng) -> tuple[QueryBatch, torch.Tensor, torch.Tensor]:
    """objects: per object a list of (assembled points, normals, fracture) per fragment.

    Every fragment gets a random input frame; the returned ``coords`` are the assembled points
    after a global rotation + offset (a method's frame is arbitrary), ``frac_prob`` the labels.
    """
    coord_in, normal_in, coords, frac, part, part_obj, part_local, q_counts = [], [], [], [], [], [], [], []
    for b, frags in enumerate(objects):
        G = random_rotation(rng)
        shift = rng.uniform(-0.5, 0.5, 3)
        for i, (p, n, f) in enumerate(frags):
            R = random_rotation(rng)
            c = p.mean(0)
            coord_in.append((p - c) @ R.T)
            normal_in.append(n @ R.T)
            coords.append(p @ G.T + shift)
            frac.append(f)
            part += [len(part_obj)] * len(p)
            part_obj.append(b)
            part_local.append(i)
        q_counts.append(sum(len(p) for p, _, _ in frags))
    f32 = lambda x: torch.tensor(np.concatenate(x), dtype=torch.float32)  # noqa: E731
    P, B = len(part_obj), len(objects)
    k = max(len(o) for o in objects)
    part_t = torch.tensor(part)
    batch = QueryBatch(
        coord_in=f32(coord_in),
        normal_in=f32(normal_in),
        coord_gt=torch.zeros(len(part), 3),
        part=part_t,
        offset_obj=offsets_from_counts(torch.tensor(q_counts)),
        offset_part=offsets_from_counts(torch.bincount(part_t, minlength=P)),
        part_obj=torch.tensor(part_obj),
        part_local=torch.tensor(part_local),
        anchor=torch.tensor([i == 0 for i in part_local]),
        known=torch.tensor([i == 0 for i in part_local]),
        hard=torch.tensor([i == 0 for i in part_local]),
        frac_label=f32(frac),
        contact=torch.zeros(B, k, k),
        partner=torch.full((len(part),), -1),
        num_parts=torch.tensor([len(o) for o in objects]),
        scale=torch.ones(B),
        dense_coord=f32(coord_in),
        dense_normal=f32(normal_in),
        offset_dense=offsets_from_counts(torch.bincount(part_t, minlength=P)),
    )
    return batch, f32(coords), f32(frac)


def moved(frag, dx):
    p, n, f = frag
    return p + [dx, 0.0, 0.0], n, f


@pytest.fixture(scope="module")
def slabs():
    rng = np.random.default_rng(0)
    return [slab(i, rng) for i in range(3)]


def test_mating_kept_pushed_in_and_separated_rejected(slabs):
    a, b, c = slabs
    objects = [
        [a, b, c],  # correct assembly
        [a, moved(b, -0.12)],  # b pushed 0.12 (of its 0.3 width) into a
        [a, moved(b, 0.3)],  # b pulled away: no interpenetration, fracture faces 0.3 apart
    ]
    batch, coords, frac_prob = make_batch(objects, np.random.default_rng(1))
    contact = torch.zeros(3, 3, 3)
    contact[0] = torch.tensor([[0, 0.9, 0.1], [0.9, 0, 0.8], [0.1, 0.8, 0]])
    contact[1, :2, :2] = contact[2, :2, :2] = torch.tensor([[0, 0.9], [0.9, 0]])
    verifier = VoxelVerifier()
    out = verifier.verify(coords, frac_prob, contact, batch)
    first = {(e.first, e.second): e for e in out[0].edges}
    assert list(first) == [(0, 1), (1, 2), (0, 2)]  # all candidates (top_k=2), best score first
    assert first[(0, 1)].kept and first[(1, 2)].kept and first[(0, 1)].reason == "kept"
    assert first[(0, 1)].overlap < 0.1 and first[(0, 1)].fracture_match > 0.8
    assert not first[(0, 2)].kept and first[(0, 2)].reason.startswith("fracture regions do not meet")
    assert out[0].stable == [0, 1, 2]
    pushed = out[1].edges[0]
    assert not pushed.kept and pushed.overlap > 0.3
    assert pushed.reason == f"interpenetration {pushed.overlap:.2f} > 0.30"
    apart = out[2].edges[0]
    assert not apart.kept and apart.overlap == 0.0 and apart.fracture_match == 0.0
    assert apart.reason == "fracture regions do not meet (0.00 < 0.10)"
    assert out[1].stable == [] and out[2].stable == []
    mask = stable_mask(out, batch)
    assert mask.tolist() == [True, True, True, False, False, False, False]
    d = out[0].to_dict()
    assert d["kept"] == [[0, 1], [1, 2]] and d["rejected"][0]["edge"] == [0, 2]


def test_interpenetration_grows_with_push_depth(slabs):
    a, b, _ = slabs
    depths = (0.0, 0.05, 0.1, 0.2)
    batch, coords, frac_prob = make_batch([[a, moved(b, -d)] for d in depths], np.random.default_rng(2))
    contact = torch.tensor([[0, 1.0], [1.0, 0]]).expand(len(depths), 2, 2)
    out = VoxelVerifier(tau_overlap=1.0).verify(coords, frac_prob, contact, batch)
    overlaps = [o.edges[0].overlap for o in out]
    assert overlaps[0] < 0.05
    assert all(x < y for x, y in zip(overlaps, overlaps[1:], strict=False))
    # a slab pushed by d of its 0.3 width shares about d / 0.3 of its volume
    assert overlaps[3] == pytest.approx(0.2 / 0.3, abs=0.15)


def hemisphere_shell(sign: int, rng: np.random.Generator, outer=0.5, inner=0.48, n=3000):
    """Half (z * sign > 0) of a thin spherical shell; fracture region = the annulus at z = 0."""

    def sphere(count, r):
        v = rng.normal(size=(count, 3))
        v /= np.linalg.norm(v, axis=1, keepdims=True)
        return v * r, v

    po, no = sphere(n, outer)
    pi, ni = sphere(int(n * (inner / outer) ** 2), inner)
    pts, nrm = np.vstack([po, pi]), np.vstack([no, -ni])
    keep = pts[:, 2] * sign > 0
    rad, th = np.sqrt(rng.uniform(inner**2, outer**2, 300)), rng.uniform(0, 2 * np.pi, 300)
    ring = np.stack([rad * np.cos(th), rad * np.sin(th), np.zeros(300)], 1)
    frac = np.r_[np.zeros(keep.sum(), dtype=bool), np.ones(300, dtype=bool)]
    return np.vstack([pts[keep], ring]), np.vstack([nrm[keep], np.tile([0.0, 0.0, -sign], (300, 1))]), frac


def test_thin_shells_mating_kept_overlapping_rejected():
    rng = np.random.default_rng(3)
    top, bottom = hemisphere_shell(1, rng), hemisphere_shell(-1, rng)
    R = axis_angle_matrix([1, 0, 0], 90.0)  # swings the bottom half over half of the top half
    swung = (bottom[0] @ R.T, bottom[1] @ R.T, bottom[2])
    batch, coords, frac_prob = make_batch([[top, bottom], [top, swung]], np.random.default_rng(4))
    out = VoxelVerifier().verify(coords, frac_prob, torch.ones(2, 2, 2), batch)
    mating, overlapping = out[0].edges[0], out[1].edges[0]
    assert mating.kept and mating.overlap < 0.1  # walls (0.02) are thinner than a voxel (0.05)
    assert not overlapping.kept and overlapping.overlap == pytest.approx(0.5, abs=0.15)


def test_candidates_threshold_and_top_k():
    s = np.array([[0, 0.9, 0.2, 0.1], [0.9, 0, 0.6, 0.3], [0.2, 0.6, 0, 0.05], [0.1, 0.3, 0.05, 0]])
    assert candidate_edges(s, 0.5, 0) == [(0, 1), (1, 2)]
    assert candidate_edges(s, 0.5, 1) == [(0, 1), (1, 2), (1, 3)]  # 3's best partner is 1
    assert candidate_edges(s, 2.0, 1) == [(0, 1), (1, 2), (1, 3)]
    assert candidate_edges(np.zeros((1, 1)), 0.5, 2) == []


def test_voxel_helpers():
    keys = voxels.occupied(np.array([[0.01, 0.01, 0.01], [0.02, 0.03, 0.04], [-0.01, 0.0, 0.0]]), 0.05)
    assert voxels.unpack(keys).tolist() == [[-1, 0, 0], [0, 0, 0]]
    assert len(voxels.dilate(keys[1:], 1)) == 27 and len(voxels.dilate(keys, 1)) == 36
    box = trimesh.creation.box(extents=(0.5, 0.5, 0.5))
    pts, face = trimesh.sample.sample_surface(box, 6000, seed=0)
    inside = voxels.interior(pts, box.face_normals[face], 0.05)
    assert len(inside) == 10**3  # centres of a 10^3 grid fill the 0.5 cube exactly
    assert np.abs(voxels.unpack(inside)).max() <= 5


def test_registered_and_built_from_a_recipe_node():
    v = load_plugins().registry.build("verifier", {"name": "voxel", "tau_overlap": 0.4, "top_k": 3}, "eval.verifier")
    assert isinstance(v, VoxelVerifier) and v.tau_overlap == 0.4 and v.top_k == 3


def test_warped_voronoi_object_at_gt_and_with_a_fragment_moved_inside_another():
    from sare.data.preprocess import pose_object, sample_object
    from sare.data.sample import collate
    from sare.data.shapes import make_shape
    from sare.fragments import Fragment, FragmentSet

    reg = load_plugins().registry
    rng = np.random.default_rng(1)
    pieces = reg.build("fracturer", {"name": "voronoi"}, "f").fracture(make_shape("blob", rng), 5, 1)
    frags = [Fragment(f"p{i}", np.asarray(p.vertices), np.asarray(p.faces)) for i, p in enumerate(pieces)]
    fs = FragmentSet("blob", frags, poses=np.tile(np.eye(4), (5, 1, 1)))
    batch = collate(
        [pose_object(sample_object(fs, reg.build("allocator", {"name": "area"}, "a"), 2048, rng), rng)]
    )
    everything = torch.ones_like(batch.contact)
    gt = batch.contact[0]
    out = VoxelVerifier(threshold=0.0).verify(batch.coord_gt, batch.frac_label, everything, batch)[0]
    true_kept = [e.kept for e in out.edges if gt[e.first, e.second] > 0]
    assert sum(true_kept) >= 0.8 * len(true_kept) and len(true_kept) >= 4
    assert not any(e.kept for e in out.edges if gt[e.first, e.second] == 0)
    assert out.stable == [0, 1, 2, 3, 4]
    # move a contact partner's centroid onto fragment i's: the pair must be rejected as interpenetrating
    e = next(e for e in out.edges if e.kept)
    ends = batch.offset_part
    starts = ends - batch.part_counts()
    coords = batch.coord_gt.clone()
    si, sj = slice(int(starts[e.first]), int(ends[e.first])), slice(int(starts[e.second]), int(ends[e.second]))
    coords[sj] += coords[si].mean(0) - coords[sj].mean(0)
    moved_out = VoxelVerifier(threshold=0.0).verify(coords, batch.frac_label, everything, batch)[0]
    pair = next(d for d in moved_out.edges if (d.first, d.second) == (e.first, e.second))
    assert not pair.kept and pair.reason.startswith("interpenetration") and pair.overlap > 0.5
