"""Point Transformer V3 (Wu et al., CVPR 2024) U-Net in plain torch, Pointcept parameter layout.

Module and parameter names follow Pointcept's ``PT-v3m1`` (``embedding.stem.conv.weight``,
``enc.enc0.block0.cpe.0.weight``, ``enc.enc1.down.proj.weight``, ``dec.dec0.up.proj_skip.0.weight``
...), so its state dicts load strictly. RPE, PDNorm and the encoder-only mode are not provided.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import torch
from torch import Tensor, nn

from sare.ops.scatter import segment_csr

from .attention import PatchMap, SerializedAttention, patch_map
from .serialization import MAX_DEPTH, encode, serialization_depth
from .sparse_conv import SubMConv3d


@dataclass
class Points:
    """One level of the point hierarchy; segments (``batch``) are the fragments."""

    coord: Tensor  # (N, 3)
    feat: Tensor  # (N, C)
    grid_coord: Tensor  # (N, 3) int64, >= 0
    batch: Tensor  # (N,) segment index, non-decreasing
    num_segments: int
    depth: int  # bits per axis of the serialization codes
    code: Tensor  # (O, N) one row per order
    order: Tensor  # (O, N) argsort of code
    inverse: Tensor  # (O, N) inverse permutation of order
    cache: dict = field(default_factory=dict)  # neighbour maps, patch maps
    parent: Points | None = None  # the finer level this one was pooled from
    pooling_inverse: Tensor | None = None  # (N_parent,) index into this level

    @property
    def offset(self) -> Tensor:
        counts = torch.bincount(self.batch, minlength=self.num_segments)
        return torch.cumsum(counts, 0)

    def patches(self, patch_size: int) -> PatchMap:
        key = f"patch{patch_size}"
        if key not in self.cache:
            self.cache[key] = patch_map(self.offset, patch_size)
        return self.cache[key]


def _orders_and_inverse(code: Tensor) -> tuple[Tensor, Tensor]:
    order = torch.argsort(code, dim=1)
    inverse = torch.empty_like(order)
    inverse.scatter_(1, order, torch.arange(code.shape[1], device=code.device).expand_as(order))
    return order, inverse


def _shuffled(code: Tensor, order: Tensor, inverse: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    perm = torch.randperm(code.shape[0]).to(code.device)
    return code[perm], order[perm], inverse[perm]


def serialize(
    coord: Tensor,
    feat: Tensor,
    grid_coord: Tensor,
    batch: Tensor,
    num_segments: int,
    orders: Sequence[str],
    shuffle: bool,
    depth: int | None = None,
) -> Points:
    """Codes for every order (``batch << 3*depth | key``), optionally in shuffled order.

    ``depth`` defaults to the bits the grid needs (Pointcept). The Hilbert curve's orientation
    depends on the depth, so pass a fixed one to keep each segment's order independent of the
    others' extent.
    """
    depth = serialization_depth(grid_coord) if depth is None else depth
    if depth > MAX_DEPTH or 3 * depth + max(num_segments, 1).bit_length() > 63:
        raise ValueError(
            f"voxel grid needs {depth} bits per axis (max {MAX_DEPTH}) for {num_segments} fragments; "
            "increase grid_size"
        )
    code = torch.stack([encode(grid_coord, batch, depth, o) for o in orders])
    order, inverse = _orders_and_inverse(code)
    if shuffle:
        code, order, inverse = _shuffled(code, order, inverse)
    return Points(coord, feat, grid_coord, batch, num_segments, depth, code, order, inverse)


class DropPath(nn.Module):
    """Stochastic depth per point (row)."""

    def __init__(self, p: float):
        super().__init__()
        self.drop_prob = p

    def forward(self, x: Tensor) -> Tensor:
        if not self.training or self.drop_prob == 0.0:
            return x
        keep = x.new_empty(x.shape[0], *([1] * (x.dim() - 1))).bernoulli_(1 - self.drop_prob)
        return x * keep / (1 - self.drop_prob)


def _bn(channels: int) -> nn.BatchNorm1d:
    return nn.BatchNorm1d(channels, eps=1e-3, momentum=0.01)


class MLP(nn.Module):
    def __init__(self, channels: int, hidden: int, drop: float):
        super().__init__()
        self.fc1 = nn.Linear(channels, hidden)
        self.act = nn.GELU()
        self.fc2 = nn.Linear(hidden, channels)
        self.drop = nn.Dropout(drop)

    def forward(self, x: Tensor) -> Tensor:
        return self.drop(self.fc2(self.drop(self.act(self.fc1(x)))))


class Block(nn.Module):
    """xCPE (SubMConv 3^3 + Linear + LN) residual, then attention and MLP residuals."""

    def __init__(
        self,
        channels: int,
        num_heads: int,
        patch_size: int,
        order_index: int,
        indice_key: str,
        mlp_ratio: float,
        qkv_bias: bool,
        attn_drop: float,
        proj_drop: float,
        drop_path: float,
        pre_norm: bool,
        cpe_backend: str,
        attn_backend: str,
    ):
        super().__init__()
        self.pre_norm = pre_norm
        self.cpe = nn.ModuleList(
            [
                SubMConv3d(channels, channels, 3, bias=True, indice_key=indice_key, backend=cpe_backend),
                nn.Linear(channels, channels),
                nn.LayerNorm(channels),
            ]
        )
        self.norm1 = nn.ModuleList([nn.LayerNorm(channels)])
        self.attn = SerializedAttention(
            channels, num_heads, patch_size, order_index, qkv_bias, attn_drop, proj_drop, attn_backend
        )
        self.norm2 = nn.ModuleList([nn.LayerNorm(channels)])
        self.mlp = nn.ModuleList([MLP(channels, int(channels * mlp_ratio), proj_drop)])
        self.drop_path = DropPath(drop_path) if drop_path > 0.0 else nn.Identity()

    def forward(self, pts: Points) -> Points:
        conv, linear, norm = self.cpe
        feat = pts.feat + norm(linear(conv(pts.feat, pts.grid_coord, pts.batch, pts.cache)))
        i = self.attn.order_index % pts.order.shape[0]
        pmap = pts.patches(self.attn.patch_size)
        x = self.norm1[0](feat) if self.pre_norm else feat
        feat = feat + self.drop_path(self.attn(x, pts.order[i], pts.inverse[i], pmap))
        if not self.pre_norm:
            feat = self.norm1[0](feat)
        x = self.norm2[0](feat) if self.pre_norm else feat
        feat = feat + self.drop_path(self.mlp[0](x))
        if not self.pre_norm:
            feat = self.norm2[0](feat)
        return replace(pts, feat=feat)


class SerializedPooling(nn.Module):
    """Merge the points of each parent voxel (code >> 3 per stride-2 level): max of features,
    mean of coordinates; remembers the parent level for :class:`SerializedUnpooling`."""

    def __init__(self, in_channels: int, out_channels: int, stride: int, shuffle_orders: bool):
        super().__init__()
        if stride < 2 or stride & (stride - 1):
            raise ValueError(f"pooling stride must be a power of two >= 2, got {stride}")
        self.levels = int(math.log2(stride))
        self.shuffle_orders = shuffle_orders
        self.proj = nn.Linear(in_channels, out_channels)
        self.norm = nn.ModuleList([_bn(out_channels)])
        self.act = nn.GELU()

    def forward(self, pts: Points) -> Points:
        levels = self.levels if self.levels <= pts.depth else 0
        code = pts.code >> (3 * levels)
        _, cluster, counts = torch.unique(code[0], sorted=True, return_inverse=True, return_counts=True)
        indices = torch.argsort(cluster, stable=True)
        indptr = torch.cat([counts.new_zeros(1), torch.cumsum(counts, 0)])
        head = indices[indptr[:-1]]
        code = code[:, head]
        order, inverse = _orders_and_inverse(code)
        if self.shuffle_orders and self.training:
            code, order, inverse = _shuffled(code, order, inverse)
        feat = segment_csr(self.proj(pts.feat)[indices], indptr, "max")
        return Points(
            coord=segment_csr(pts.coord[indices], indptr, "mean"),
            feat=self.act(self.norm[0](feat)),
            grid_coord=pts.grid_coord[head] >> levels,
            batch=pts.batch[head],
            num_segments=pts.num_segments,
            depth=pts.depth - levels,
            code=code,
            order=order,
            inverse=inverse,
            parent=pts,
            pooling_inverse=cluster,
        )


class SerializedUnpooling(nn.Module):
    """Back to the parent level: ``proj_skip(parent) + proj(coarse)[pooling_inverse]``."""

    def __init__(self, in_channels: int, skip_channels: int, out_channels: int):
        super().__init__()
        self.proj = nn.Sequential(nn.Linear(in_channels, out_channels), _bn(out_channels), nn.GELU())
        self.proj_skip = nn.Sequential(nn.Linear(skip_channels, out_channels), _bn(out_channels), nn.GELU())

    def forward(self, pts: Points) -> Points:
        parent = pts.parent
        if parent is None or pts.pooling_inverse is None:
            raise ValueError("unpooling needs a level produced by SerializedPooling")
        return replace(parent, feat=self.proj_skip(parent.feat) + self.proj(pts.feat)[pts.pooling_inverse])


class Embedding(nn.Module):
    """Stem: SubMConv 5^3 (no bias) + BN + GELU."""

    def __init__(self, in_channels: int, channels: int, cpe_backend: str):
        super().__init__()
        conv = SubMConv3d(in_channels, channels, 5, bias=False, indice_key="stem", backend=cpe_backend)
        self.stem = nn.ModuleDict({"conv": conv, "norm": _bn(channels), "act": nn.GELU()})

    def forward(self, pts: Points) -> Points:
        feat = self.stem["conv"](pts.feat, pts.grid_coord, pts.batch, pts.cache)
        return replace(pts, feat=self.stem["act"](self.stem["norm"](feat)))


class PointTransformerV3(nn.Module):
    """The PTv3 U-Net: ``forward(points) -> points`` at input resolution with ``dec_channels[0]``
    features. Arguments are Pointcept's (see :class:`sare_ptv3.encoder.PTv3Encoder`)."""

    def __init__(
        self,
        in_channels: int,
        order: Sequence[str],
        stride: Sequence[int],
        enc_depths: Sequence[int],
        enc_channels: Sequence[int],
        enc_num_head: Sequence[int],
        enc_patch_size: Sequence[int],
        dec_depths: Sequence[int],
        dec_channels: Sequence[int],
        dec_num_head: Sequence[int],
        dec_patch_size: Sequence[int],
        mlp_ratio: float = 4.0,
        qkv_bias: bool = True,
        attn_drop: float = 0.0,
        proj_drop: float = 0.0,
        drop_path: float = 0.3,
        pre_norm: bool = True,
        shuffle_orders: bool = True,
        cpe_backend: str = "torch",
        attn_backend: str = "sdpa",
    ):
        super().__init__()
        stages = len(enc_depths)
        lengths = {
            "stride": (len(stride), stages - 1),
            "enc_channels": (len(enc_channels), stages),
            "enc_num_head": (len(enc_num_head), stages),
            "enc_patch_size": (len(enc_patch_size), stages),
            "dec_depths": (len(dec_depths), stages - 1),
            "dec_channels": (len(dec_channels), stages - 1),
            "dec_num_head": (len(dec_num_head), stages - 1),
            "dec_patch_size": (len(dec_patch_size), stages - 1),
        }
        for name, (got, want) in lengths.items():
            if got != want:
                raise ValueError(f"{name} has {got} entries but enc_depths implies {want}")
        self.order = tuple(order)
        self.shuffle_orders = shuffle_orders
        block_args = dict(
            mlp_ratio=mlp_ratio, qkv_bias=qkv_bias, attn_drop=attn_drop, proj_drop=proj_drop,
            pre_norm=pre_norm, cpe_backend=cpe_backend, attn_backend=attn_backend,
        )  # fmt: skip
        self.embedding = Embedding(in_channels, enc_channels[0], cpe_backend)
        enc_dp = torch.linspace(0, drop_path, sum(enc_depths), device="cpu").tolist()
        self.enc = nn.ModuleDict()
        for s in range(stages):
            stage = nn.ModuleDict()
            if s > 0:
                stage["down"] = SerializedPooling(
                    enc_channels[s - 1], enc_channels[s], stride[s - 1], shuffle_orders
                )
            for i in range(enc_depths[s]):
                stage[f"block{i}"] = Block(
                    enc_channels[s], enc_num_head[s], enc_patch_size[s], i % len(self.order), f"stage{s}",
                    drop_path=enc_dp[sum(enc_depths[:s]) + i], **block_args,
                )  # fmt: skip
            self.enc[f"enc{s}"] = stage
        dec_dp = torch.linspace(0, drop_path, sum(dec_depths), device="cpu").tolist()
        channels = list(dec_channels) + [enc_channels[-1]]
        self.dec = nn.ModuleDict()
        for s in reversed(range(stages - 1)):
            stage = nn.ModuleDict({"up": SerializedUnpooling(channels[s + 1], enc_channels[s], channels[s])})
            rates = dec_dp[sum(dec_depths[:s]) : sum(dec_depths[: s + 1])][::-1]
            for i in range(dec_depths[s]):
                stage[f"block{i}"] = Block(
                    channels[s], dec_num_head[s], dec_patch_size[s], i % len(self.order), f"stage{s}",
                    drop_path=rates[i], **block_args,
                )  # fmt: skip
            self.dec[f"dec{s}"] = stage
        self.out_channels = channels[0]

    def forward(self, pts: Points) -> Points:
        pts = self.embedding(pts)
        for stage in self.enc.values():
            for module in stage.values():
                pts = module(pts)
        for stage in self.dec.values():
            for module in stage.values():
                pts = module(pts)
        return pts
