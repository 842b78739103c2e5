"""SARe-Gen (paper §4.1-4.2): conditioning tokens, the rectified-flow loss with structural heads,
sampling and pose recovery. Components come in already built (see :mod:`sare.model.build`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import torch
from torch import Tensor, nn

from sare.batch import QueryBatch
from sare.geometry.kabsch import kabsch_segments
from sare.interfaces import Backbone, Encoder, Guide, Head, Sampler, SurfaceHead
from sare.model.fourier import Fourier


@dataclass
class Prediction:
    coords: Tensor  # (N, 3) assembled query positions
    rotations: Tensor  # (P, 3, 3) input frame -> assembled frame (normalised units)
    translations: Tensor  # (P, 3)
    structure: dict[str, Tensor]  # head target -> probabilities (read at ``structure_time``)
    noise: Tensor  # (N, 3) the noise endpoint the pass started from


class SAReGen(nn.Module):
    """c = φ([z; γ(q_in); γ(n_in)]) + e_part(i) + e_known(s_i)  (paper eq. 7), then the backbone."""

    def __init__(
        self,
        *,
        encoder: Encoder,
        backbone: Backbone,
        heads: dict[str, Head],
        head_layer: int,
        max_parts: int,
        fourier_freqs: int = 10,
        timestep: str = "uniform",
        prediction: str = "velocity",
        head_time: float | None = None,
        surface_head: SurfaceHead | None = None,
    ):
        super().__init__()
        if prediction not in ("velocity", "x0"):
            raise ValueError(f"prediction must be 'velocity' or 'x0', got '{prediction}'")
        self.prediction = prediction
        if backbone.output == "rigid" and prediction != "x0":
            raise ValueError("a backbone with output 'rigid' predicts the clean assembly: set model.prediction: x0")
        if heads and not 1 <= head_layer <= backbone.num_layers:
            raise ValueError(f"head_layer {head_layer} must be in 1..{backbone.num_layers} (the backbone's layers)")
        if timestep not in ("uniform", "u_shaped"):
            raise ValueError(f"timestep must be 'uniform' or 'u_shaped', got '{timestep}'")
        self.encoder, self.backbone = encoder, backbone
        self.heads = nn.ModuleDict(heads)
        self.head_layer, self.max_parts, self.timestep = head_layer, max_parts, timestep
        #: None: the heads read the flow pass; a flow time: they are trained on a pass of their own there
        self.head_time = head_time
        #: fracture probability on dense samples, fitted before the flow trains (not part of its loss)
        self.surface_head = surface_head
        self.fourier = Fourier(fourier_freqs)
        width = backbone.width
        self.phi = nn.Linear(encoder.latent_dim + 2 * self.fourier.out_dim(3), width)
        self.part_embed = nn.Embedding(max_parts, width)
        self.known_embed = nn.Embedding(2, width)

    # -- conditioning -------------------------------------------------------------------------
    def condition(self, batch: QueryBatch) -> Tensor:
        if int(batch.num_parts.max()) > self.max_parts:
            raise ValueError(f"an object has {int(batch.num_parts.max())} fragments; this model supports at most {self.max_parts}")
        z = self.encoder(batch)
        c = self.phi(torch.cat([z, self.fourier(batch.coord_in), self.fourier(batch.normal_in)], -1))
        return c + self.part_embed(batch.slots[batch.part]) + self.known_embed(batch.known[batch.part].long())

    def draw_slots(self, batch: QueryBatch, generators: list[torch.Generator]) -> QueryBatch:
        """``batch`` with each object's fragments given distinct embedding slots drawn out of all
        ``max_parts`` (one generator per object): training on K <= 5 then trains every slot, so
        the same checkpoint takes any K up to ``max_parts`` (fragment order carries no meaning)."""
        slots = [torch.randperm(self.max_parts, generator=g)[: int(k)] for g, k in zip(generators, batch.num_parts.tolist())]
        return replace(batch, part_slot=torch.cat(slots).to(batch.device))

    def _layers(self) -> tuple[int, ...]:
        return (self.head_layer,) if len(self.heads) else ()

    # -- training -----------------------------------------------------------------------------
    def sample_t(self, num: int, generator: torch.Generator, device: torch.device) -> Tensor:
        r = torch.rand(num, generator=generator, device=device)
        if self.timestep == "u_shaped":  # RPF: more weight near both ends
            u = torch.asinh((2 * r - 1) * torch.sinh(torch.tensor(4.0))) / 4
            r = ((u + 1) / 2).clamp(0.01, 1.0)
        return r

    def loss(self, batch: QueryBatch, noise: Tensor, t: Tensor) -> dict[str, Tensor]:
        """Loss terms for one batch; ``noise`` (N, 3) and ``t`` (B,) come from the caller's RNG.

        Every term is a mean over objects of per-object means, so splitting a batch across
        processes (DDP) averages to the same value.
        """
        x0 = batch.coord_gt
        hard = batch.query_mask(batch.hard)[:, None]
        x_t = _blend(x0, noise, t[batch.query_obj()][:, None], hard)
        target = torch.where(hard, torch.zeros_like(x0), noise - x0)
        cond = self.condition(batch)
        out = self.backbone(x_t, t, cond, batch, self._layers() if self.head_time is None else ())
        if self.prediction == "x0":  # the network output is the clean assembly; v follows from it
            per_query = ((torch.where(hard, x0, out.velocity) - x0) ** 2).mean(-1)
        else:
            per_query = ((out.velocity - target) ** 2).mean(-1)
        terms = {"flow": batch.object_mean(per_query)}
        total = terms["flow"]
        hidden = out.hidden
        if self.heads and self.head_time is not None:  # the heads' own pass, where they are read
            s = self.head_time
            hidden = self.backbone(_blend(x0, noise, s, hard), torch.full_like(t, s), cond, batch, self._layers()).hidden
        for name, head in self.heads.items():
            logits = head(hidden[self.head_layer], batch)
            terms[name] = head.loss(logits, batch)
            total = total + head.weight * terms[name]
        terms["loss"] = total
        return terms

    def forward(self, batch: QueryBatch, noise: Tensor, t: Tensor) -> dict[str, Tensor]:
        """Training forward (what DistributedDataParallel wraps): the loss terms."""
        return self.loss(batch, noise, t)

    # -- inference ----------------------------------------------------------------------------
    @torch.no_grad()
    def predict(
        self, batch: QueryBatch, sampler: Sampler, noise: Tensor, guide: Guide | None = None, structure_time: float = 0.0
    ) -> Prediction:
        """Sample the assembly; the heads are read at flow time ``structure_time`` on the way
        back from the sample to this pass's noise: 0 on the sampled assembly, 1 on the noise
        alone (shape only, which does not inherit a wrong assembly)."""
        cond = self.condition(batch)

        def field(x: Tensor, t: Tensor) -> Tensor:
            out = self.backbone(x, t, cond, batch).velocity
            if self.prediction == "x0":
                return (x - out) / t[batch.query_obj()][:, None].clamp_min(1e-4)
            return out

        coords = sampler.sample(field, noise, batch, guide)
        x_s = _blend(coords, noise, structure_time, batch.query_mask(batch.hard)[:, None])
        final = self.backbone(x_s, torch.full((batch.num_objects,), structure_time, device=coords.device), cond, batch, self._layers())
        structure = {
            head.target: head.probabilities(head(final.hidden[self.head_layer], batch)) for head in self.heads.values()
        }
        rot, trans = kabsch_segments(batch.coord_in, coords, batch.offset_part)
        return Prediction(coords, rot, trans, structure, noise)

    @torch.no_grad()
    def assembly_error(self, batch: QueryBatch, coords: Tensor, noises: list[Tensor], times: tuple[float, ...]) -> Tensor:
        """(N,) how far the flow moves each query of a candidate assembly ``coords`` (N, 3): the
        mean, over every noise in ``noises`` and flow time in ``times``, of the squared distance
        from the clean assembly the network predicts from ``coords`` noised to that time (0 for
        hard-clamped queries). A right assembly is nearly a fixed point of the denoiser; a wrong
        fragment is pulled away."""
        cond = self.condition(batch)
        hard = batch.query_mask(batch.hard)[:, None]
        total = coords.new_zeros(len(coords))
        for noise in noises:
            for t in times:
                x_t = _blend(coords, noise, t, hard)
                out = self.backbone(x_t, torch.full((batch.num_objects,), t, device=coords.device), cond, batch).velocity
                clean = out if self.prediction == "x0" else x_t - t * out  # x_t = (1 - t) x0 + t noise, v = noise - x0
                total += ((clean - coords) ** 2).sum(-1)
        return torch.where(hard[:, 0], 0.0, total / (len(noises) * len(times)))


def _blend(clean: Tensor, noise: Tensor, t: Tensor | float, hard: Tensor) -> Tensor:
    """The flow's state at time ``t``: ``(1 - t) * clean + t * noise``, hard (known) queries clean."""
    return torch.where(hard, clean, (1 - t) * clean + t * noise)
