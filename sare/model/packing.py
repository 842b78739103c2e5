"""Flat <-> padded conversion for segment-wise attention (fragments or objects)."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from sare.batch import counts_from_offsets, segment_ids


@dataclass
class Padding:
    """Index maps from a flat (N, …) tensor to (S, L, …) padded segments."""

    seg: Tensor  # (N,) segment of each element
    pos: Tensor  # (N,) position inside its segment
    mask: Tensor  # (S, L) True where an element exists
    length: int

    @classmethod
    def from_offsets(cls, offset: Tensor) -> Padding:
        counts = counts_from_offsets(offset)
        seg = segment_ids(offset)
        starts = offset - counts
        pos = torch.arange(seg.numel(), device=offset.device) - starts[seg]
        length = int(counts.max()) if counts.numel() else 0
        mask = torch.arange(length, device=offset.device)[None, :] < counts[:, None]
        return cls(seg, pos, mask, length)

    def pad(self, x: Tensor) -> Tensor:
        out = x.new_zeros((self.mask.shape[0], self.length, *x.shape[1:]))
        out[self.seg, self.pos] = x
        return out

    def unpad(self, x: Tensor) -> Tensor:
        return x[self.seg, self.pos]

    def attention_mask(self) -> Tensor:
        """(S, 1, L, L) boolean SDPA mask: keys must exist; padded queries see themselves only."""
        keys = self.mask[:, None, None, :]
        eye = torch.eye(self.length, dtype=torch.bool, device=self.mask.device)[None, None]
        return keys | eye
