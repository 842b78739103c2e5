"""Point-cloud DiT: one token per query; per layer part-wise self-attention (within a fragment),
global self-attention (over the object) and a GEGLU feed-forward; adaLN scale/shift on t;
RMS-norm on q and k. Attention runs within fragments / objects without padding
(``segments.py``: equal-length groups on CPU, varlen kernels through nested tensors on CUDA; no
flash-attn import anywhere).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from sare.batch import QueryBatch
from sare.interfaces import Backbone, BackboneOutput
from sare.model.fourier import Fourier
from sare.ops.scatter import segment_offsets

from .segments import Segments, check_backend, segment_attention


def timestep_embedding(t: Tensor, dim: int) -> Tensor:
    """Sinusoidal embedding of t in [0, 1] (cos first), (B,) -> (B, dim)."""
    half = dim // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half, device=t.device, dtype=torch.float32) / half)
    args = t.float()[:, None] * freqs[None] * 1000.0
    return torch.cat([args.cos(), args.sin()], -1)


class AdaLayerNorm(nn.Module):
    """LayerNorm without affine, modulated by ``(1 + scale)`` and ``shift`` from the time embedding
    (computed once per object, ``temb`` (B, T), and handed to its queries by ``query_obj`` (N,))."""

    def __init__(self, width: int, time_dim: int):
        super().__init__()
        self.norm = nn.LayerNorm(width, elementwise_affine=False, eps=1e-6)
        self.modulation = nn.Linear(time_dim, 2 * width)
        nn.init.zeros_(self.modulation.weight)
        nn.init.zeros_(self.modulation.bias)

    def forward(self, x: Tensor, temb: Tensor, query_obj: Tensor) -> Tensor:
        scale, shift = self.modulation(temb)[query_obj].chunk(2, -1)
        return self.norm(x) * (1 + scale) + shift


class Attention(nn.Module):
    def __init__(self, width: int, heads: int, qk_norm: bool):
        super().__init__()
        self.heads = heads
        self.qkv = nn.Linear(width, 3 * width, bias=False)
        self.out = nn.Linear(width, width)
        head_dim = width // heads
        self.q_norm = nn.RMSNorm(head_dim, eps=1e-6) if qk_norm else nn.Identity()
        self.k_norm = nn.RMSNorm(head_dim, eps=1e-6) if qk_norm else nn.Identity()

    def forward(self, x: Tensor, segments: Segments) -> Tensor:
        n, w = x.shape
        q, k, v = self.qkv(x).view(n, 3, self.heads, w // self.heads).unbind(1)
        q, k = self.q_norm(q), self.k_norm(k)
        return self.out(segment_attention(q, k, v, segments).reshape(n, w))


class GEGLU(nn.Module):
    def __init__(self, width: int, mult: int):
        super().__init__()
        self.proj = nn.Linear(width, 2 * width * mult)
        self.out = nn.Linear(width * mult, width)

    def forward(self, x: Tensor) -> Tensor:
        h, gate = self.proj(x).chunk(2, -1)
        return self.out(h * F.gelu(gate))


class DiTLayer(nn.Module):
    def __init__(self, width: int, heads: int, time_dim: int, ff_mult: int, qk_norm: bool):
        super().__init__()
        self.norm_part = AdaLayerNorm(width, time_dim)
        self.attn_part = Attention(width, heads, qk_norm)
        self.norm_global = AdaLayerNorm(width, time_dim)
        self.attn_global = Attention(width, heads, qk_norm)
        self.norm_ff = nn.LayerNorm(width)
        self.ff = GEGLU(width, ff_mult)

    def forward(self, x: Tensor, temb: Tensor, query_obj: Tensor, part: Segments, obj: Segments) -> Tensor:
        x = x + self.attn_part(self.norm_part(x, temb, query_obj), part)
        x = x + self.attn_global(self.norm_global(x, temb, query_obj), obj)
        return x + self.ff(self.norm_ff(x))


class PointDiT(Backbone):
    """Paper size (RPF): width 512, 6 layers, 8 heads, GEGLU x4.

    ``output="points"`` (the paper's) predicts one 3-vector per query. ``output="rigid"`` pools the
    final tokens per fragment into one rigid motion (6D rotation + translation) and returns every
    query moved by its fragment's motion: an exactly rigid clean estimate, for ``prediction: x0``.
    ``attention`` picks how attention runs within segments (``segments.py``): ``auto`` (jagged on
    CUDA, grouped elsewhere), ``grouped``, ``jagged`` or ``padded``; all give the same output.
    """

    TEST_CONFIG = {"width": 32, "num_layers": 2, "heads": 2, "ff_mult": 2, "time_dim": 32, "fourier_freqs": 4}

    def __init__(
        self,
        width: int = 512,
        num_layers: int = 6,
        heads: int = 8,
        ff_mult: int = 4,
        time_dim: int = 256,
        qk_norm: bool = True,
        fourier_freqs: int = 10,
        output: str = "points",
        attention: str = "auto",
    ):
        super().__init__()
        if width % heads:
            raise ValueError(f"width {width} is not divisible by heads {heads}")
        if output not in ("points", "rigid"):
            raise ValueError(f"output must be 'points' or 'rigid', got '{output}'")
        self.attention = check_backend(attention)
        self.output = output
        self.width, self.num_layers, self.time_dim = width, num_layers, time_dim
        self.fourier = Fourier(fourier_freqs)
        self.x_embed = nn.Linear(self.fourier.out_dim(3), width)
        self.time_mlp = nn.Sequential(nn.Linear(time_dim, width), nn.SiLU(), nn.Linear(width, width), nn.SiLU())
        self.layers = nn.ModuleList(DiTLayer(width, heads, width, ff_mult, qk_norm) for _ in range(num_layers))
        self.final = nn.Sequential(nn.LayerNorm(width), nn.Linear(width, width), nn.SiLU(), nn.Linear(width, 3 if output == "points" else 9))
        if output == "rigid":  # start at the identity pose: 6D rotation [1,0,0, 0,1,0], no translation
            nn.init.zeros_(self.final[-1].weight)
            with torch.no_grad():
                self.final[-1].bias.copy_(torch.tensor([1.0, 0, 0, 0, 1, 0, 0, 0, 0]))

    def forward(
        self, x_t: Tensor, t: Tensor, cond: Tensor, batch: QueryBatch, layers: Sequence[int] = ()
    ) -> BackboneOutput:
        query_obj = batch.query_obj()
        temb = self.time_mlp(timestep_embedding(t, self.time_dim))  # (B, width)
        part = Segments.build(batch.offset_part, self.attention)
        obj = Segments.build(batch.offset_obj, self.attention)
        h = cond + self.x_embed(self.fourier(x_t))
        hidden: dict[int, Tensor] = {}
        for index, layer in enumerate(self.layers, start=1):
            h = layer(h, temb, query_obj, part, obj)
            if index in layers:
                hidden[index] = h
        with torch.autocast(device_type=h.device.type, enabled=False):
            if self.output == "points":
                return BackboneOutput(self.final(h.float()), hidden)
            pose = self.final(segment_offsets(h.float(), batch.offset_part, reduce="mean"))  # (P, 9)
            rot = rotation_6d(pose[:, :6])
            return BackboneOutput((rot[batch.part] @ batch.coord_in[..., None])[..., 0] + pose[batch.part, 6:], hidden)


def rotation_6d(x: Tensor) -> Tensor:
    """(P, 6) -> (P, 3, 3) rotations by Gram-Schmidt on two vectors (Zhou et al. 2019)."""
    a = F.normalize(x[:, :3], dim=-1)
    b = F.normalize(x[:, 3:] - (a * x[:, 3:]).sum(-1, keepdim=True) * a, dim=-1)
    return torch.stack([a, b, torch.cross(a, b, dim=-1)], dim=-2)
