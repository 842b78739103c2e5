"""Pose recovery: Kabsch recovers random rigid poses, never returns a reflection."""

from __future__ import annotations

import torch

from sare.geometry.kabsch import apply_segments, kabsch, kabsch_segments, to_matrix


def random_rotations(n: int, generator: torch.Generator) -> torch.Tensor:
    q = torch.randn(n, 4, generator=generator, dtype=torch.float64)
    q = q / q.norm(dim=-1, keepdim=True)
    w, x, y, z = q.unbind(-1)
    return torch.stack(
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
         2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
         2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1).view(n, 3, 3)


def test_kabsch_recovers_random_poses_to_1e5():
    g = torch.Generator().manual_seed(0)
    rot = random_rotations(64, g)
    t = torch.randn(64, 3, generator=g, dtype=torch.float64)
    src = torch.randn(64, 30, 3, generator=g, dtype=torch.float64)
    dst = src @ rot.transpose(1, 2) + t[:, None]
    r_hat, t_hat = kabsch(src.float(), dst.float())
    assert (r_hat.double() - rot).abs().max() < 1e-5
    assert (t_hat.double() - t).abs().max() < 1e-5


def test_kabsch_fixes_reflections():
    g = torch.Generator().manual_seed(1)
    src = torch.randn(50, 3, generator=g)
    mirrored = src * torch.tensor([1.0, 1.0, -1.0])
    r_hat, _ = kabsch(src, mirrored)
    assert torch.allclose(torch.det(r_hat), torch.tensor(1.0), atol=1e-5)


def test_segments_match_per_fragment_solutions_and_export():
    g = torch.Generator().manual_seed(2)
    counts = torch.tensor([5, 40, 12])
    offset = torch.cumsum(counts, 0)
    rot = random_rotations(3, g).float()
    t = torch.randn(3, 3, generator=g)
    src = torch.randn(int(counts.sum()), 3, generator=g)
    dst = apply_segments(rot, t, src, offset)
    r_hat, t_hat = kabsch_segments(src, dst, offset)
    assert torch.allclose(r_hat, rot, atol=1e-5) and torch.allclose(t_hat, t, atol=1e-5)
    mat = to_matrix(r_hat, t_hat)
    homo = torch.cat([src[:5], torch.ones(5, 1)], -1)
    assert torch.allclose((homo @ mat[0].T)[:, :3], dst[:5], atol=1e-5)
