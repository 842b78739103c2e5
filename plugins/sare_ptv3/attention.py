"""Serialized patch attention: points sorted along a curve, cut into patches of K per fragment.

Patches never cross fragments. A fragment of ``n >= K`` points gets ``ceil(n / K)`` patches; the
last one is its last K points, overlapping the one before (each point takes its output from its
own, first, patch), which is what Pointcept's padding by copying earlier points amounts to. A
fragment of ``n < K`` points is one patch of its n points, so one small fragment does not shrink
K for the whole batch. Such short patches are attended without padding: full patches run as one
unmasked SDPA batch and short ones in groups of equal length (deep levels, where fragments have
shrunk below K, would otherwise pay K² per fragment).
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from sare.precision import attention


@dataclass
class PatchMap:
    """Index maps from serialized (sorted) positions to patches of size ``K``."""

    gather: Tensor  # (P, K) serialized position of each patch slot
    valid: Tensor  # (P, K) bool, False on padded slots
    slot: Tensor  # (N,) flat index ``patch * K + slot`` holding each serialized position's output
    has_padding: bool
    groups: tuple[tuple[int, Tensor], ...] = ()  # with padding: (length n, patches of n valid points)


def patch_map(offset: Tensor, patch_size: int) -> PatchMap:
    """Patches for segments with end offsets ``offset`` (segments must be contiguous and sorted)."""
    k = patch_size
    counts = torch.diff(offset, prepend=offset.new_zeros(1)).long()
    starts = offset.long() - counts
    num_patches = (counts + k - 1) // k  # an empty segment has none
    seg = torch.repeat_interleave(torch.arange(counts.numel(), device=offset.device), num_patches)
    first_patch = torch.cumsum(num_patches, 0) - num_patches
    local = torch.arange(seg.numel(), device=offset.device) - first_patch[seg]
    patch_start = torch.minimum(local * k, torch.clamp(counts[seg] - k, min=0))  # within segment
    t = torch.arange(k, device=offset.device)
    valid = t[None] < counts[seg][:, None]
    within = torch.minimum(patch_start[:, None] + t[None], counts[seg][:, None] - 1)
    gather = starts[seg][:, None] + within
    # each serialized position -> its own patch (r // K) and the slot inside it
    n = int(offset[-1]) if offset.numel() else 0
    point_seg = torch.repeat_interleave(torch.arange(counts.numel(), device=offset.device), counts)
    r = torch.arange(n, device=offset.device) - starts[point_seg]
    own = r // k
    patch = first_patch[point_seg] + own
    slot = patch * k + (r - patch_start[patch])
    lengths = valid.sum(1)
    has_padding = bool((lengths < k).any())
    groups = tuple((n, (lengths == n).nonzero()[:, 0]) for n in torch.unique(lengths).tolist()) if has_padding else ()
    return PatchMap(gather, valid, slot, has_padding, groups)


def flash_attn_available() -> bool:
    return importlib.util.find_spec("flash_attn") is not None


class SerializedAttention(nn.Module):
    """Multi-head attention inside serialized patches (Pointcept ``attn.qkv`` / ``attn.proj``).

    ``qkv`` packs q, k, v chunk-major: ``(3, heads, C / heads)``. ``backend="flash"`` uses
    ``flash_attn_varlen_qkvpacked_func`` in bf16 when the input is on CUDA and flash-attn is
    importable; otherwise ``F.scaled_dot_product_attention``.
    """

    def __init__(
        self,
        channels: int,
        num_heads: int,
        patch_size: int,
        order_index: int = 0,
        qkv_bias: bool = True,
        attn_drop: float = 0.0,
        proj_drop: float = 0.0,
        backend: str = "sdpa",
    ):
        super().__init__()
        if channels % num_heads:
            raise ValueError(f"channels {channels} is not divisible by num_heads {num_heads}")
        if backend not in ("sdpa", "flash"):
            raise ValueError(f"attention backend '{backend}' is not one of sdpa, flash")
        self.channels, self.num_heads, self.patch_size = channels, num_heads, patch_size
        self.order_index, self.attn_drop, self.backend = order_index, attn_drop, backend
        self.qkv = nn.Linear(channels, 3 * channels, bias=qkv_bias)
        self.proj = nn.Linear(channels, channels)
        self.proj_drop = nn.Dropout(proj_drop)

    def forward(self, feat: Tensor, order: Tensor, inverse: Tensor, pmap: PatchMap) -> Tensor:
        qkv = self.qkv(feat)[order]  # serialized
        drop = self.attn_drop if self.training else 0.0
        if self.backend == "flash" and feat.is_cuda and flash_attn_available():
            out = self._flash(qkv, pmap, drop)
        else:
            out = self._sdpa(qkv, pmap, drop)
        return self.proj_drop(self.proj(out[inverse]))

    def _sdpa(self, qkv: Tensor, pmap: PatchMap, drop: float) -> Tensor:
        h, c = self.num_heads, self.channels
        p, k = pmap.gather.shape

        def attend(gather: Tensor) -> Tensor:  # (r, n) serialized positions -> (r, n, C)
            r, n = gather.shape
            q, key, v = qkv[gather].reshape(r, n, 3, h, c // h).permute(2, 0, 3, 1, 4).unbind(0)
            return attention(q, key, v, dropout_p=drop).transpose(1, 2).reshape(r, n, c)

        if not pmap.has_padding:
            return attend(pmap.gather).reshape(p * k, c)[pmap.slot]
        out = qkv.new_zeros((p, k, c))
        for n, patches in pmap.groups:  # a short patch's first n slots are its n points
            out[patches, :n] = attend(pmap.gather[patches, :n]).to(out.dtype)
        return out.reshape(p * k, c)[pmap.slot]

    def _flash(self, qkv: Tensor, pmap: PatchMap, drop: float) -> Tensor:
        from flash_attn import flash_attn_varlen_qkvpacked_func

        h, c = self.num_heads, self.channels
        lengths = pmap.valid.sum(1)
        cu_seqlens = F.pad(torch.cumsum(lengths, 0), (1, 0)).int()
        tokens = qkv[pmap.gather[pmap.valid]].reshape(-1, 3, h, c // h)
        out = (
            flash_attn_varlen_qkvpacked_func(
                tokens.to(torch.bfloat16), cu_seqlens, max_seqlen=self.patch_size, dropout_p=drop
            )
            .reshape(-1, c)
            .to(qkv.dtype)
        )
        compact = torch.cumsum(pmap.valid.flatten(), 0) - 1  # flat slot -> row of `out`
        return out[compact[pmap.slot]]
