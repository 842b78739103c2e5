"""Rigid pose recovery from point correspondences (Kabsch with reflection fix)."""

from __future__ import annotations

import torch
from torch import Tensor

from sare.batch import segment_ids


def kabsch(src: Tensor, dst: Tensor, weights: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """Best rigid (R, t) with ``dst ≈ src @ R.T + t`` for batched point sets.

    ``src``, ``dst``: (..., n, 3); ``weights``: (..., n) or None. Returns R (..., 3, 3) with
    det(R) = +1 and t (..., 3). Computed in float64 for stability.
    """
    dtype = src.dtype
    src, dst = src.double(), dst.double()
    w = torch.ones(src.shape[:-1], dtype=src.dtype, device=src.device) if weights is None else weights.double()
    w = w / w.sum(-1, keepdim=True).clamp_min(1e-12)
    mu_s = (w[..., None] * src).sum(-2)
    mu_d = (w[..., None] * dst).sum(-2)
    cov = ((src - mu_s[..., None, :]) * w[..., None]).transpose(-1, -2) @ (dst - mu_d[..., None, :])
    u, _, vh = torch.linalg.svd(cov)
    d = torch.sign(torch.det(vh.transpose(-1, -2) @ u.transpose(-1, -2)))
    d = torch.where(d == 0, torch.ones_like(d), d)
    diag = torch.ones(*d.shape, 3, dtype=src.dtype, device=src.device)
    diag[..., 2] = d
    rot = vh.transpose(-1, -2) @ torch.diag_embed(diag) @ u.transpose(-1, -2)
    t = mu_d - (rot @ mu_s[..., None])[..., 0]
    return rot.to(dtype), t.to(dtype)


def kabsch_segments(src: Tensor, dst: Tensor, offset: Tensor) -> tuple[Tensor, Tensor]:
    """Kabsch per fragment of a flat packed batch: src, dst (N, 3), ``offset`` (P,) end offsets.

    Pads the segments to a common length with zero weights and solves all P problems at once.
    Returns R (P, 3, 3), t (P, 3).
    """
    seg = segment_ids(offset)
    counts = torch.diff(offset, prepend=offset.new_zeros(1))
    num, longest = counts.numel(), int(counts.max())
    starts = offset - counts
    pos = torch.arange(src.shape[0], device=src.device) - starts[seg]
    shape = (num, longest, 3)
    s = src.new_zeros(shape).index_put_((seg, pos), src)
    d = dst.new_zeros(shape).index_put_((seg, pos), dst)
    w = src.new_zeros((num, longest)).index_put_((seg, pos), torch.ones_like(src[:, 0]))
    return kabsch(s, d, w)


def to_matrix(rot: Tensor, t: Tensor) -> Tensor:
    """(…,3,3) and (…,3) -> (…,4,4) homogeneous transforms."""
    out = torch.zeros(*rot.shape[:-2], 4, 4, dtype=rot.dtype, device=rot.device)
    out[..., :3, :3] = rot
    out[..., :3, 3] = t
    out[..., 3, 3] = 1
    return out


def apply_segments(rot: Tensor, t: Tensor, points: Tensor, offset: Tensor) -> Tensor:
    """Apply per-fragment (R, t) to flat packed points (N, 3)."""
    seg = segment_ids(offset)
    return (rot[seg] @ points[..., None])[..., 0] + t[seg]
