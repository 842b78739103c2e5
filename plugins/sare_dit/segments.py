"""Self-attention within the contiguous segments of a flat token sequence (fragments or objects).

Three ways to run the same attention, chosen by name:

- ``grouped`` (CPU default): segments of equal length are gathered next to each other and each
  group runs as one unmasked ``scaled_dot_product_attention`` batch. No token is padded and no
  mask is built, so the CPU's fused (flash) kernel runs at its unmasked speed; objects of one
  query budget are a single group, so global attention is one call.
- ``jagged`` (CUDA default): the segments as a nested jagged tensor; PyTorch dispatches its SDPA
  to the varlen flash / memory-efficient kernels (on CPU it falls back to a per-segment math
  path, which materializes the scores: correct, slow).
- ``padded``: every segment padded to the longest one with a key mask. The reference in tests.

FlexAttention block masks were not chosen: off CUDA they need ``torch.compile``'s C++ backend
(and a recompile per batch shape), and on CUDA the jagged path reaches the same varlen kernels.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor

from sare.batch import counts_from_offsets
from sare.errors import close_match
from sare.model.packing import Padding
from sare.precision import attention

BACKENDS = ("auto", "grouped", "jagged", "padded")


def check_backend(name: str) -> str:
    """``name`` if it is a backend; else a ValueError naming the options."""
    if name not in BACKENDS:
        raise ValueError(f"attention backend '{name}' is not one of {', '.join(BACKENDS)}.{close_match(name, BACKENDS)}")
    return name


def resolve_backend(name: str, device: torch.device) -> str:
    """``auto`` -> ``jagged`` on CUDA, ``grouped`` elsewhere; other names pass through."""
    if check_backend(name) == "auto":
        return "jagged" if device.type == "cuda" else "grouped"
    return name


@dataclass(frozen=True)
class Segments:
    """A plan for attention within segments, built once per forward and shared by all layers."""

    backend: str
    offset: Tensor  # (S,) end offsets
    groups: tuple[tuple[int, int], ...] = ()  # grouped: (length, segments) in gathered order
    order: Tensor | None = None  # grouped: token gather that makes the groups contiguous (None: identity)
    inverse: Tensor | None = None  # grouped: its inverse permutation
    padding: Padding | None = None  # padded: index maps
    mask: Tensor | None = None  # padded: (S, 1, L, L) boolean mask
    lengths: tuple[int, int] = (0, 0)  # jagged: the shortest and longest segment

    @classmethod
    def build(cls, offset: Tensor, backend: str) -> Segments:
        backend = resolve_backend(backend, offset.device)
        if backend == "padded":
            pad = Padding.from_offsets(offset)
            return cls(backend, offset, padding=pad, mask=pad.attention_mask())
        counts = counts_from_offsets(offset)
        if backend == "jagged":
            return cls(backend, offset, lengths=(int(counts.min()), int(counts.max())) if counts.numel() else (0, 0))
        return cls._grouped(offset, counts)

    @classmethod
    def _grouped(cls, offset: Tensor, counts: Tensor) -> Segments:
        lengths, num = torch.unique(counts, return_counts=True)  # sorted by length
        groups = tuple((int(n), int(c)) for n, c in zip(lengths.tolist(), num.tolist()) if n > 0)
        if len(groups) <= 1:  # all segments of one length (or none): the flat order already works
            return cls("grouped", offset, groups)
        seg_order = torch.sort(counts, stable=True).indices
        starts = (offset - counts)[seg_order]
        sizes = counts[seg_order]
        first = torch.repeat_interleave(starts - (torch.cumsum(sizes, 0) - sizes), sizes)
        order = first + torch.arange(first.numel(), device=offset.device)
        inverse = torch.empty_like(order)
        inverse[order] = torch.arange(order.numel(), device=offset.device)
        return cls("grouped", offset, groups, order, inverse)


def segment_attention(q: Tensor, k: Tensor, v: Tensor, segments: Segments) -> Tensor:
    """Softmax attention of flat ``(N, H, D)`` q, k, v within each segment -> ``(N, H, D)``."""
    if segments.backend == "padded":
        return _padded(q, k, v, segments)
    if segments.backend == "jagged":
        return _jagged(q, k, v, segments)
    return _grouped(q, k, v, segments)


def _grouped(q: Tensor, k: Tensor, v: Tensor, segments: Segments) -> Tensor:
    if segments.order is not None:
        q, k, v = q[segments.order], k[segments.order], v[segments.order]
    n, h, d = q.shape
    outs, start = [], 0
    for length, count in segments.groups:
        rows = slice(start, start + length * count)
        # (count, H, length, D), contiguous: the CPU kernel runs 10-25 % faster than on strided views
        blocks = (x[rows].view(count, length, h, d).transpose(1, 2).contiguous() for x in (q, k, v))
        out = attention(*blocks)
        outs.append(out.transpose(1, 2).reshape(length * count, h, d))
        start += length * count
    if not outs:  # no tokens
        return q.new_zeros((n, h, d))
    out = torch.cat(outs) if len(outs) > 1 else outs[0]
    return out if segments.inverse is None else out[segments.inverse]


def _jagged(q: Tensor, k: Tensor, v: Tensor, segments: Segments) -> Tensor:
    offsets = F.pad(segments.offset, (1, 0)).long()

    def nested(x: Tensor) -> Tensor:  # (S, H, j, D)
        shortest, longest = segments.lengths
        return torch.nested.nested_tensor_from_jagged(
            x.contiguous(), offsets, min_seqlen=shortest, max_seqlen=longest
        ).transpose(1, 2)

    out = F.scaled_dot_product_attention(nested(q), nested(k), nested(v))
    return out.transpose(1, 2).values()


def _padded(q: Tensor, k: Tensor, v: Tensor, segments: Segments) -> Tensor:
    pad = segments.padding
    q, k, v = (pad.pad(x).transpose(1, 2) for x in (q, k, v))  # (S, H, L, D)
    out = attention(q, k, v, attn_mask=segments.mask)
    return pad.unpad(out.transpose(1, 2))
