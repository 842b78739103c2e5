"""ShapeVAE point cross-attention encoder (Hunyuan3D-2 architecture, our own implementation).

Per fragment: Fourier-embed queries and dense surface samples (xyz + normal + sharp flag), project
both with the shared ``input_proj``, one cross-attention block (queries x surface), ``num_layers``
self-attention blocks over the fragment's queries, ``ln_post``, then ``pre_kl``; the latent is the
posterior mean (first ``embed_dim`` channels). Released models: width 1024, 16 heads, 8 layers,
embed_dim 64, 8 frequencies without π. Parameter names match the public checkpoint, so
``checkpoint=`` loads its ``encoder.*`` / ``pre_kl.*`` tensors strictly.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import Tensor, nn

from sare.batch import QueryBatch
from sare.errors import ConfigError
from sare.interfaces import Encoder
from sare.model.fourier import Fourier
from sare.model.packing import Padding
from sare.model.weights import read_state_dict
from sare_shapevae.blocks import ResidualCrossAttentionBlock, Transformer

POINT_FEATS = 4  # unit normal + sharp-edge flag (0 for uniform surface samples)
#: values of ``frame``: coordinates as the batch gives them (object-normalised, times
#: ``input_scale``), or each fragment in its own box as Hunyuan3D-2 trained on shapes
FRAMES = ("object", "box")
#: Hunyuan3D-2's training normalisation: bbox-centred, longest side 2 * 0.9999
BOX_HALF_SIDE = 0.9999


class _Body(nn.Module):
    """Holds the submodules under the checkpoint's ``encoder.`` prefix."""

    def __init__(self, width: int, heads: int, num_layers: int, num_freqs: int, qkv_bias: bool, qk_norm: bool):
        super().__init__()
        self.fourier = Fourier(num_freqs, include_input=True, include_pi=False)
        self.input_proj = nn.Linear(self.fourier.out_dim(3) + POINT_FEATS, width)
        self.cross_attn = ResidualCrossAttentionBlock(width, heads, qkv_bias, qk_norm)
        self.self_attn = Transformer(width, num_layers, heads, qkv_bias, qk_norm)
        self.ln_post = nn.LayerNorm(width)

    def embed(self, xyz: Tensor, normal: Tensor) -> Tensor:
        flag = xyz.new_zeros(*xyz.shape[:-1], 1)
        return self.input_proj(torch.cat([self.fourier(xyz), normal, flag], -1))


class ShapeVAEEncoder(Encoder):
    TEST_CONFIG = {"width": 32, "heads": 2, "num_layers": 1, "embed_dim": 16, "num_freqs": 4, "frozen": False}

    def __init__(
        self,
        width: int = 1024,
        heads: int = 16,
        num_layers: int = 8,
        embed_dim: int = 64,
        num_freqs: int = 8,
        qkv_bias: bool = False,
        qk_norm: bool = True,
        frozen: bool = True,
        checkpoint: str | None = None,
        input_scale: float = 1.0,
        frame: str = "object",
    ):
        super().__init__()
        if width % heads:
            raise ValueError(f"width {width} is not divisible by heads {heads}")
        if frame not in FRAMES:
            raise ValueError(f"frame must be one of {', '.join(FRAMES)}, got '{frame}'")
        self.frame = frame
        self.encoder = _Body(width, heads, num_layers, num_freqs, qkv_bias, qk_norm)
        self.pre_kl = nn.Linear(width, 2 * embed_dim)
        self.latent_dim = embed_dim
        self.input_scale = input_scale
        if checkpoint:
            self.load_checkpoint(checkpoint)
        if frozen:
            self.freeze()

    def load_checkpoint(self, path: str | Path) -> None:
        """Strictly load ``encoder.*`` and ``pre_kl.*`` from a Hunyuan3D ShapeVAE file."""
        state = read_state_dict(path, what="ShapeVAE weights")
        wanted = {k: v for k, v in state.items() if k.startswith(("encoder.", "pre_kl."))}
        if not wanted:
            raise ConfigError(
                f"{path}: no 'encoder.*' / 'pre_kl.*' weights (a decoder-only ShapeVAE release?); "
                "use a '-withencoder' checkpoint"
            )
        own = self.state_dict()
        missing = sorted(set(own) - set(wanted))
        unexpected = sorted(set(wanted) - set(own))
        if missing or unexpected:
            raise ConfigError(f"{path}: checkpoint does not match the encoder config (missing {missing[:3]}, unexpected {unexpected[:3]})")
        for key, value in wanted.items():
            if value.shape != own[key].shape:
                raise ConfigError(f"{path}: '{key}' has shape {tuple(value.shape)}, the config expects {tuple(own[key].shape)}")
        self.load_state_dict({k: v.float() for k, v in wanted.items()}, strict=True)

    def _frame(self, batch: QueryBatch, dpad: Padding) -> tuple[Tensor, Tensor]:
        """(query, dense) coordinates the encoder sees. ``box``: each fragment's dense samples
        centred on their bounding box and scaled to Hunyuan3D-2's longest side, the queries with
        the same map (the fragment's size still reaches the model through φ's γ(q_in))."""
        if self.frame == "object":
            return batch.coord_in * self.input_scale, batch.dense_coord * self.input_scale
        pts, mask = dpad.pad(batch.dense_coord), dpad.mask[..., None]
        low = torch.where(mask, pts, pts.new_tensor(float("inf"))).amin(1)
        high = torch.where(mask, pts, pts.new_tensor(float("-inf"))).amax(1)
        centre, half = (low + high) / 2, ((high - low).amax(-1, keepdim=True) / 2).clamp_min(1e-9)
        dense_part = torch.repeat_interleave(torch.arange(len(low), device=pts.device), dpad.mask.sum(1))
        to_box = lambda x, part: (x - centre[part]) / half[part] * BOX_HALF_SIDE  # noqa: E731
        return to_box(batch.coord_in, batch.part), to_box(batch.dense_coord, dense_part)

    def forward(self, batch: QueryBatch) -> Tensor:
        enc = self.encoder
        qpad = Padding.from_offsets(batch.offset_part)
        dpad = Padding.from_offsets(batch.offset_dense)
        coord, dense = self._frame(batch, dpad)
        queries = qpad.pad(enc.embed(coord, batch.normal_in))
        data = dpad.pad(enc.embed(dense, batch.dense_normal))
        cross_mask = dpad.mask[:, None, None, :]  # (P, 1, 1, S): a fragment sees only its own samples
        h = enc.cross_attn(queries, data, cross_mask)
        h = enc.ln_post(enc.self_attn(h, qpad.attention_mask()))
        mean = self.pre_kl(h)[..., : self.latent_dim]
        return qpad.unpad(mean)
