"""Point clouds as real data gives them (RPF's ModelNet fractures: PLY points with normals, resampled
with replacement): read without their repeats, and scrambled without losing their normals."""

from __future__ import annotations

import numpy as np

from sare.data.mesh_io import load_fragment, save_mesh
from sare.data.scramble import scramble_fracture
from sare.fragments import Fragment


def _cloud(rng: np.random.Generator, n: int = 300) -> Fragment:
    points = rng.normal(size=(n, 3))
    normals = points / np.linalg.norm(points, axis=1, keepdims=True)
    return Fragment("p", points, None, normals)


def test_repeated_points_are_read_once_in_file_order(tmp_path):
    rng = np.random.default_rng(0)
    cloud = _cloud(rng)
    pick = rng.integers(0, len(cloud.vertices), 900)  # resampled with replacement, as RPF's files are
    save_mesh(Fragment("p", cloud.vertices[pick], None, cloud.normals[pick]), tmp_path / "p.ply")
    read = load_fragment(tmp_path / "p.ply")
    first = np.sort(np.unique(pick, return_index=True)[1])
    assert np.array_equal(read.vertices, cloud.vertices[pick[first]])
    assert np.array_equal(read.normals, cloud.normals[pick[first]])


def test_scrambled_point_clouds_keep_their_normals(tmp_path):
    rng = np.random.default_rng(1)
    src = tmp_path / "fracture_0"
    clouds = [_cloud(rng), _cloud(rng)]
    for i, c in enumerate(clouds):
        save_mesh(c, src / f"part_{i:03d}.ply")
    poses = scramble_fracture(src, tmp_path / "inst", seed=3)
    assert sorted(poses) == ["piece_0.ply", "piece_1.ply"]
    for i, c in enumerate(clouds):
        back = load_fragment(tmp_path / "inst" / f"piece_{i}.ply")
        T = poses[f"piece_{i}.ply"]
        # the scramble shuffles the point order: compare point and normal rows, each set sorted the same way
        got = np.hstack([back.vertices @ T[:3, :3].T + T[:3, 3], back.normals @ T[:3, :3].T])
        want = np.hstack([c.vertices, c.normals])
        assert np.allclose(got[np.lexsort(got[:, :3].T)], want[np.lexsort(want[:, :3].T)], atol=1e-9)
