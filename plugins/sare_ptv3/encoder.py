"""Encoder ``ptv3``: a Point Transformer V3 U-Net run on every fragment, one latent per query."""

from __future__ import annotations

from pathlib import Path

import torch
from torch import Tensor

from sare.batch import QueryBatch
from sare.interfaces import Encoder
from sare.model.weights import read_state_dict
from sare.ops.scatter import scatter

from .checkpoint import load_strict
from .model import PointTransformerV3, serialize
from .serialization import MAX_DEPTH, ORDERS, z_order_encode

IN_CHANNELS = 6  # xyz + normal



#: Pointcept's PTv3 base U-Net (46,166,272 parameters): ``PTv3Encoder(**POINTCEPT_BASE)``
POINTCEPT_BASE = dict(
    enc_depths=(2, 2, 2, 6, 2),
    enc_channels=(32, 64, 128, 256, 512),
    enc_num_head=(2, 4, 8, 16, 32),
    enc_patch_size=(1024,) * 5,
    dec_depths=(2, 2, 2, 2),
    dec_channels=(64, 64, 128, 256),
    dec_num_head=(4, 4, 8, 16),
    dec_patch_size=(1024,) * 4,
    stride=(2, 2, 2, 2),
)

class PTv3Encoder(Encoder):
    """PTv3 on each fragment's dense samples plus its queries, in the fragment's input frame.

    The points of all fragments (``dense_coord``/``dense_normal`` and ``coord_in``/``normal_in``)
    are voxelised per fragment at ``grid_size`` (features: mean xyz and mean normal of the points
    in a voxel) and every fragment is one sample of the PTv3 batch, so attention patches, sparse
    convolutions and pooling never mix fragments. A query's latent is the U-Net output of its
    voxel, ``latent_dim = dec_channels[0]``. Codes use a fixed depth of 16 bits per axis (Pointcept
    takes the bits the batch needs), so a fragment's curve does not depend on the others. BatchNorm in training mode uses statistics of the
    whole batch (as in Pointcept); in eval mode a latent depends only on its own fragment.

    The defaults are a tiny CPU configuration. Pointcept's base ``PT-v3m1`` configuration is
    ``enc_depths=(2, 2, 2, 6, 2)``, ``enc_channels=(32, 64, 128, 256, 512)``,
    ``enc_num_head=(2, 4, 8, 16, 32)``, ``enc_patch_size=(1024,) * 5``, ``dec_depths=(2, 2, 2, 2)``,
    ``dec_channels=(64, 64, 128, 256)``, ``dec_num_head=(4, 4, 8, 16)``,
    ``dec_patch_size=(1024,) * 4``, ``stride=(2, 2, 2, 2)``, ``drop_path=0.3``, grid 0.01 for
    objects (ModelNet40 config), 46.2 M parameters. Without flash attention use patches of about
    128 (Pointcept's advice).

    ``order`` lists serialization curves; block i of a stage uses ``order[i % len(order)]``; with
    ``shuffle_orders`` the list is permuted on every training forward and at every pooling (eval
    keeps the given order, so a frozen encoder is deterministic). ``cpe_backend="spconv"`` and
    ``attn_backend="flash"`` use those libraries on CUDA when importable (the torch/SDPA path
    otherwise). ``weights`` is a Pointcept checkpoint (``.pth``/``.safetensors``) loaded
    strictly into the backbone; ``frozen`` puts the encoder in eval mode without gradients.
    """

    def __init__(
        self,
        enc_depths: tuple[int, ...] = (1, 1, 1),
        enc_channels: tuple[int, ...] = (16, 32, 64),
        enc_num_head: tuple[int, ...] = (1, 2, 4),
        enc_patch_size: tuple[int, ...] = (64, 64, 64),
        dec_depths: tuple[int, ...] = (1, 1),
        dec_channels: tuple[int, ...] = (16, 32),
        dec_num_head: tuple[int, ...] = (1, 2),
        dec_patch_size: tuple[int, ...] = (64, 64),
        stride: tuple[int, ...] = (2, 2),
        order: tuple[str, ...] = ("z", "z-trans", "hilbert", "hilbert-trans"),
        shuffle_orders: bool = True,
        grid_size: float = 0.02,
        mlp_ratio: float = 4.0,
        qkv_bias: bool = True,
        attn_drop: float = 0.0,
        proj_drop: float = 0.0,
        drop_path: float = 0.0,
        pre_norm: bool = True,
        cpe_backend: str = "torch",
        attn_backend: str = "sdpa",
        weights: str | None = None,
        frozen: bool = False,
    ):
        super().__init__()
        unknown = [o for o in order if o not in ORDERS]
        if unknown or not order:
            raise ValueError(f"order {list(order)} must be a non-empty list of {', '.join(ORDERS)}")
        if grid_size <= 0:
            raise ValueError(f"grid_size must be positive, got {grid_size}")
        self.grid_size = grid_size
        self.backbone = PointTransformerV3(
            IN_CHANNELS, order, stride, enc_depths, enc_channels, enc_num_head, enc_patch_size,
            dec_depths, dec_channels, dec_num_head, dec_patch_size, mlp_ratio, qkv_bias, attn_drop,
            proj_drop, drop_path, pre_norm, shuffle_orders, cpe_backend, attn_backend,
        )  # fmt: skip
        self.latent_dim = self.backbone.out_channels
        if weights is not None:
            self.load_pointcept(weights)
        if frozen:
            self.freeze()

    def load_pointcept(self, source: str | Path | dict[str, Tensor]) -> None:
        """Load a Pointcept PTv3 state dict strictly into the backbone (see :mod:`.checkpoint`)."""
        state, name = (
            (source, "state dict")
            if isinstance(source, dict)
            else (read_state_dict(source, what="PTv3 weights"), str(source))
        )
        load_strict(self.backbone, state, name)

    def forward(self, batch: QueryBatch) -> Tensor:
        num_frag = batch.num_fragments
        coord = torch.cat([batch.dense_coord, batch.coord_in])
        normal = torch.cat([batch.dense_normal, batch.normal_in])
        part = torch.cat([batch.dense_part(), batch.part]).long()
        grid = torch.floor(coord / self.grid_size).long()
        grid = grid - scatter(grid, part, num_frag, "min")[part]
        if grid.numel() and int(grid.max()) >= 1 << MAX_DEPTH:
            raise ValueError(
                f"grid_size {self.grid_size} puts more than 2^{MAX_DEPTH} voxels along a fragment axis; increase it"
            )
        key = part << (3 * MAX_DEPTH) | z_order_encode(grid, MAX_DEPTH)
        _, voxel, counts = torch.unique(key, sorted=True, return_inverse=True, return_counts=True)
        num_vox = counts.numel()
        v_coord = scatter(coord, voxel, num_vox, "mean")
        v_feat = torch.cat([v_coord, scatter(normal, voxel, num_vox, "mean")], dim=1)
        v_grid = scatter(grid, voxel, num_vox, "max")
        v_part = scatter(part, voxel, num_vox, "max")
        shuffle = self.backbone.shuffle_orders and self.training
        pts = serialize(v_coord, v_feat, v_grid, v_part, num_frag, self.backbone.order, shuffle, MAX_DEPTH)
        out = self.backbone(pts).feat
        return out[voxel[batch.dense_coord.shape[0] :]]
