"""``descriptor_mlp``: a surface head that reads local geometry on the registrar's dense samples.

An MLP on :func:`sare_heads.descriptors.describe` (standardised with the training split's mean and
spread), fitted with BCE on the ground-truth fracture labels of the training split's fragments.
Measured on the quickstart's held-out fractures it separates fracture strips from the walls beside
them far better than the per-query head read at the nearest query (docs/results/rotation).
"""

from __future__ import annotations

from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from sare.interfaces import SurfaceHead, SurfacePoints
from sare.workers import available_cores
from sare_heads.descriptors import SCALES, describe, descriptor_dim


class DescriptorMLP(SurfaceHead):
    """``hidden``-wide MLP with ``layers`` hidden layers; ``steps`` Adam steps of ``batch`` samples at ``lr``."""

    TEST_CONFIG = {"steps": 20}

    def __init__(self, points: int = 2000, hidden: int = 64, layers: int = 2, steps: int = 3000, batch: int = 2048, lr: float = 3e-3):
        super().__init__()
        if min(points, hidden, layers, steps, batch) < 1 or lr <= 0:
            raise ValueError("points, hidden, layers, steps and batch must be positive, lr > 0")
        self.points, self.steps, self.batch, self.lr = points, steps, batch, lr
        dim = descriptor_dim(SCALES)
        widths = [dim] + [hidden] * layers
        body: list[nn.Module] = []
        for a, b in zip(widths, widths[1:]):
            body += [nn.Linear(a, b), nn.GELU()]
        self.mlp = nn.Sequential(*body, nn.Linear(widths[-1], 1))
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("spread", torch.ones(dim))
        self.requires_grad_(False)  # trained by :meth:`fit` alone, never by the flow's optimiser

    def forward(self, descriptors: torch.Tensor) -> torch.Tensor:
        """(n, dim) raw descriptors -> (n,) logits."""
        return self.mlp((descriptors - self.mean) / self.spread)[:, 0]

    def fit(self, surfaces: Sequence[SurfacePoints], labels: Sequence[np.ndarray], seed: int) -> dict[str, float]:
        # numpy and the KD-tree release the GIL: one thread per core, the same descriptors, in order
        with ThreadPoolExecutor(available_cores()) as pool:
            x = torch.from_numpy(np.concatenate(list(pool.map(lambda s: describe(s.points, s.normals), surfaces))))
        y = torch.from_numpy(np.concatenate(labels).astype(np.float32))
        if len(x) != len(y):
            raise ValueError(f"{len(x)} samples but {len(y)} labels")
        device = self.mean.device
        x, y = x.to(device), y.to(device)
        self.mean.copy_(x.mean(0))
        self.spread.copy_(x.std(0).clamp_min(1e-6))
        generator = torch.Generator(device="cpu").manual_seed(seed)
        self.mlp.requires_grad_(True)
        optimiser = torch.optim.Adam(self.mlp.parameters(), lr=self.lr)
        self.train()
        with torch.enable_grad():
            for _ in range(self.steps):
                pick = torch.randint(0, len(x), (min(self.batch, len(x)),), generator=generator).to(device)
                loss = F.binary_cross_entropy_with_logits(self(x[pick]), y[pick])
                optimiser.zero_grad(set_to_none=True)
                loss.backward()
                optimiser.step()
        self.mlp.zero_grad(set_to_none=True)  # no stale gradients for the flow's clipping to see
        self.mlp.requires_grad_(False)
        self.eval()
        self.fitted_flag.fill_(1.0)
        with torch.no_grad():
            final = float(F.binary_cross_entropy_with_logits(self(x), y))
        return {"samples": float(len(x)), "positive_share": float(y.mean()), "bce": final}

    def probability(self, surface: SurfacePoints) -> np.ndarray:
        with torch.no_grad():
            x = torch.from_numpy(describe(surface.points, surface.normals)).to(self.mean.device)
            return torch.sigmoid(self(x)).cpu().double().numpy()
