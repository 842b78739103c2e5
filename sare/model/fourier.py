"""NeRF-style Fourier features γ(x) = [x, sin(2^k x), cos(2^k x)]_k."""

from __future__ import annotations

import torch
from torch import Tensor, nn


class Fourier(nn.Module):
    """Log-spaced frequencies 2^0 … 2^(num_freqs-1) (optionally times π); output dim ``dim * out_factor``."""

    def __init__(self, num_freqs: int = 10, include_input: bool = True, include_pi: bool = False, linear: bool = False):
        super().__init__()
        freqs = torch.arange(1, num_freqs + 1, dtype=torch.float32) if linear else 2.0 ** torch.arange(num_freqs)
        if include_pi:
            freqs = freqs * torch.pi
        self.register_buffer("frequencies", freqs, persistent=False)
        self.include_input = include_input
        self.num_freqs = num_freqs

    def out_dim(self, dim: int) -> int:
        return dim * (2 * self.num_freqs + int(self.include_input))

    def forward(self, x: Tensor) -> Tensor:
        proj = (x[..., None] * self.frequencies).flatten(-2)
        parts = [x, proj.sin(), proj.cos()] if self.include_input else [proj.sin(), proj.cos()]
        return torch.cat(parts, -1)
