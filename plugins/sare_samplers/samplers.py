"""Euler integration of the rectified flow from noise (t=1) to the assembly (t=0).

``x_t = (1-t) x0 + t x1`` and ``v = x1 - x0``, so one Euler step is ``x += (t_next - t) v``.
With ``rigid_projection`` the step is taken through the clean estimate instead:
``x0 = x - t v`` is projected onto one rigid motion per fragment (Kabsch from the input-frame
queries), ``x1 = x + (1-t) v`` is kept, and ``x_next = (1-t_next) x0 + t_next x1``; without the
projection this is exactly the Euler step.
"""

from __future__ import annotations

import torch
from torch import Tensor

from sare.batch import QueryBatch
from sare.geometry.kabsch import apply_segments, kabsch_segments
from sare.interfaces import Guide, Sampler, VelocityField


class EulerSampler(Sampler):
    TEST_CONFIG = {"steps": 4}

    def __init__(self, steps: int = 50, rigid_projection: bool = False):
        if steps < 1:
            raise ValueError("steps must be >= 1")
        self.steps = steps
        self.rigid_projection = rigid_projection

    def grid(self, device: torch.device) -> Tensor:
        return torch.linspace(1.0, 0.0, self.steps + 1, device=device)

    def _clamp(self, x: Tensor, batch: QueryBatch) -> Tensor:
        hard = batch.query_mask(batch.hard)
        return torch.where(hard[:, None], batch.coord_in, x)

    def _step(self, x: Tensor, v: Tensor, t: float, t_next: float, batch: QueryBatch) -> Tensor:
        if not self.rigid_projection:
            return x + (t_next - t) * v
        x0, x1 = x - t * v, x + (1 - t) * v
        rot, trans = kabsch_segments(batch.coord_in, x0, batch.offset_part)
        x0 = apply_segments(rot, trans, batch.coord_in, batch.offset_part)
        return (1 - t_next) * x0 + t_next * x1

    def _blend(self, x: Tensor, t: float, x1: Tensor, guide: Guide | None) -> Tensor:
        return x

    def sample(self, field: VelocityField, x1: Tensor, batch: QueryBatch, guide: Guide | None = None) -> Tensor:
        grid = self.grid(x1.device)
        x = self._clamp(x1, batch)
        ones = torch.ones(batch.num_objects, device=x1.device)
        for t, t_next in zip(grid[:-1].tolist(), grid[1:].tolist()):
            x = self._clamp(self._blend(x, t, x1, guide), batch)
            v = field(x, ones * t)
            x = self._step(x, v, t, t_next, batch)
            x = self._clamp(self._blend(x, t_next, x1, guide), batch)
        return x


class RefineSampler(EulerSampler):
    """SARe-Refine's second pass: before every model evaluation and after every step, blend the
    stable queries towards their noise-consistent state ``(1-t) x_ref + t ε`` (ε = the pass's noise
    endpoint): ``x[m] <- (1-α) x[m] + α ((1-t) x_ref + t ε)``. Hard-clamped fragments stay exact.
    """

    def __init__(self, steps: int = 50, alpha: float = 0.5, rigid_projection: bool = False):
        super().__init__(steps, rigid_projection)
        if not 0.0 <= alpha <= 1.0:
            raise ValueError("alpha must be in [0, 1]")
        self.alpha = alpha

    def _blend(self, x: Tensor, t: float, x1: Tensor, guide: Guide | None) -> Tensor:
        if guide is None:
            return x
        alpha = self.alpha if guide.alpha is None else guide.alpha
        known = (1 - t) * guide.reference + t * x1
        blended = (1 - alpha) * x + alpha * known
        return torch.where(guide.mask[:, None], blended, x)
