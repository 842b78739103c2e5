"""Submanifold sparse 3D convolution in plain torch (spconv's ``SubMConv3d`` on CUDA if asked).

Active sites are integer voxels ``(batch, x, y, z)``. Each is hashed into one int64 key; the
neighbour at every kernel offset is found with ``searchsorted`` on the sorted keys, giving an
``(N, k^3)`` neighbour map (``-1`` where the neighbour is not active) and from it, per offset,
the (input, output) row pairs that are active. The convolution is
``out[p] = sum_o W[o] x[p + o - centre]`` (cross-correlation, like ``F.conv3d``): one matmul for
the centre offset, then gather-matmul-``index_add_`` per other offset. Autograd gives the
backward. (Gathering all k^3 neighbours into one big matmul was 1.5-2x slower forward+backward on
surface-like voxel sets, where only 30-50 % of the neighbours are active.)

The weight is stored as spconv 2.x does, ``(C_out, k, k, k, C_in)``; it equals the ``F.conv3d``
kernel ``weight.permute(0, 4, 1, 2, 3)`` on a dense grid indexed ``[b, c, x, y, z]``.
"""

from __future__ import annotations

import importlib.util
import math
from dataclasses import dataclass

import torch
from torch import Tensor, nn


def neighbour_map(grid_coord: Tensor, batch: Tensor, kernel_size: int) -> Tensor:
    """(N, kernel_size^3) index of the active neighbour at each offset, ``-1`` if none.

    Offsets run over (dx, dy, dz) in C order, each in ``[-r, r]`` with ``r = kernel_size // 2``.
    """
    r = kernel_size // 2
    g = grid_coord.long() + r
    side = int(g.max()) + r + 1 if g.numel() else 1
    if math.log2(max(side, 2)) * 3 + math.log2(int(batch.max()) + 2 if batch.numel() else 2) > 62:
        raise ValueError(f"voxel grid of side {side} is too large to hash into int64 keys")

    def hash_(coords: Tensor, b: Tensor) -> Tensor:
        return ((b * side + coords[..., 0]) * side + coords[..., 1]) * side + coords[..., 2]

    keys = hash_(g, batch.long())
    sorted_keys, perm = torch.sort(keys)
    span = torch.arange(-r, r + 1, device=g.device)
    offsets = torch.stack(torch.meshgrid(span, span, span, indexing="ij"), dim=-1).reshape(-1, 3)
    query = hash_(g[:, None, :] + offsets[None], batch.long()[:, None])  # (N, k^3)
    pos = torch.searchsorted(sorted_keys, query).clamp_(max=max(keys.numel() - 1, 0))
    found = sorted_keys[pos] == query
    return torch.where(found, perm[pos], torch.full_like(pos, -1))


@dataclass
class KernelMap:
    """Active (input row, output row) pairs per kernel offset; the centre pairs every row with itself."""

    centre: int
    pairs: list[tuple[int, Tensor, Tensor]]  # (offset index, input rows, output rows)


def kernel_map(grid_coord: Tensor, batch: Tensor, kernel_size: int) -> KernelMap:
    nbr = neighbour_map(grid_coord, batch, kernel_size)
    centre = nbr.shape[1] // 2
    pairs = []
    for o in range(nbr.shape[1]):
        if o == centre:
            continue
        out_rows = (nbr[:, o] >= 0).nonzero().flatten()
        if out_rows.numel():
            pairs.append((o, nbr[out_rows, o], out_rows))
    return KernelMap(centre, pairs)


def submanifold_conv(feat: Tensor, kmap: KernelMap, weight: Tensor, bias: Tensor | None = None) -> Tensor:
    """Apply a ``(C_out, k, k, k, C_in)`` kernel over a :class:`KernelMap`."""
    c_out, c_in = weight.shape[0], weight.shape[-1]
    kernel = weight.permute(1, 2, 3, 4, 0).reshape(-1, c_in, c_out)  # (k^3, C_in, C_out)
    out = feat @ kernel[kmap.centre]
    for o, rows_in, rows_out in kmap.pairs:
        out = out.index_add(0, rows_out, feat[rows_in] @ kernel[o])
    return out if bias is None else out + bias


def spconv_available() -> bool:
    return importlib.util.find_spec("spconv") is not None


class SubMConv3d(nn.Module):
    """``spconv.SubMConv3d`` with the same parameters (``weight`` (C_out,k,k,k,C_in), ``bias``).

    ``indice_key`` names the neighbour map; layers with the same key on the same point set share
    it. ``backend="spconv"`` runs spconv's kernel when the input is on CUDA and spconv is
    importable, and the torch path otherwise.
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        kernel_size: int = 3,
        bias: bool = True,
        indice_key: str = "subm",
        backend: str = "torch",
    ):
        super().__init__()
        if kernel_size % 2 != 1:
            raise ValueError(f"submanifold kernel size must be odd, got {kernel_size}")
        if backend not in ("torch", "spconv"):
            raise ValueError(f"sparse conv backend '{backend}' is not one of torch, spconv")
        self.in_channels, self.out_channels, self.kernel_size = in_channels, out_channels, kernel_size
        self.indice_key, self.backend = indice_key, backend
        k = kernel_size
        self.weight = nn.Parameter(torch.empty(out_channels, k, k, k, in_channels))
        self.bias = nn.Parameter(torch.zeros(out_channels)) if bias else None
        fan_in = in_channels * k**3
        nn.init.uniform_(self.weight, -(fan_in**-0.5), fan_in**-0.5)

    def forward(self, feat: Tensor, grid_coord: Tensor, batch: Tensor, cache: dict[str, Tensor]) -> Tensor:
        if self.backend == "spconv" and feat.is_cuda and spconv_available():
            return self._forward_spconv(feat, grid_coord, batch, cache)
        key = f"{self.indice_key}/k{self.kernel_size}"
        if key not in cache:
            cache[key] = kernel_map(grid_coord, batch, self.kernel_size)
        return submanifold_conv(feat, cache[key], self.weight, self.bias)

    def _forward_spconv(self, feat: Tensor, grid_coord: Tensor, batch: Tensor, cache: dict) -> Tensor:
        import spconv.pytorch as spconv

        if "spconv_module" not in self.__dict__:
            module = spconv.SubMConv3d(
                self.in_channels, self.out_channels, self.kernel_size,
                bias=self.bias is not None, indice_key=self.indice_key,
            )  # fmt: skip
            module.weight, module.bias = self.weight, self.bias  # share parameters
            self.__dict__["spconv_module"] = module  # not a registered submodule: no extra keys
        tensor = cache.get("spconv_tensor")
        if tensor is None:
            indices = torch.cat([batch[:, None], grid_coord], dim=1).int()
            shape = (grid_coord.max(0).values + 1).tolist()
            tensor = spconv.SparseConvTensor(feat, indices, shape, int(batch.max()) + 1)
        tensor = self.__dict__["spconv_module"](tensor.replace_feature(feat))
        cache["spconv_tensor"] = tensor  # carries spconv's own indice_dict between layers
        return tensor.features
