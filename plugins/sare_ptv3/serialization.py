"""Space-filling-curve codes of integer voxel coordinates (PTv3 serialization).

Orders: ``z`` (Morton; bit i of x, y, z lands at bit 3i+2, 3i+1, 3i of the key), ``hilbert``
(Skilling's transpose algorithm, x the most significant axis of each level), and their
``-trans`` variants, which swap x and y first. A batched code is ``batch << 3*depth | key``, so
sorting the codes groups points by batch element and orders them along the curve inside each.
Every level of both curves is hierarchical: ``code >> 3`` is the code of the parent voxel.
"""

from __future__ import annotations

import torch
from torch import Tensor

ORDERS = ("z", "z-trans", "hilbert", "hilbert-trans")
MAX_DEPTH = 16
_SWAP_XY = [1, 0, 2]


def serialization_depth(grid_coord: Tensor) -> int:
    """Bits per axis needed for ``grid_coord`` (non-negative ints): bit length of ``max + 1``."""
    return max(int(grid_coord.max()) + 1, 1).bit_length() if grid_coord.numel() else 1


def z_order_encode(grid_coord: Tensor, depth: int) -> Tensor:
    key = torch.zeros(grid_coord.shape[0], dtype=torch.long, device=grid_coord.device)
    g = grid_coord.long()
    for bit in range(depth):
        for axis in range(3):
            key |= ((g[:, axis] >> bit) & 1) << (3 * bit + 2 - axis)
    return key


def z_order_decode(key: Tensor, depth: int) -> Tensor:
    g = torch.zeros(key.shape[0], 3, dtype=torch.long, device=key.device)
    for bit in range(depth):
        for axis in range(3):
            g[:, axis] |= ((key >> (3 * bit + 2 - axis)) & 1) << bit
    return g


def hilbert_encode(grid_coord: Tensor, depth: int) -> Tensor:
    x = [grid_coord[:, axis].long().clone() for axis in range(3)]
    # Undo the excess work of the curve level by level, from the most significant bit down.
    q = 1 << (depth - 1)
    while q > 1:
        p = q - 1
        for i in range(3):
            on = (x[i] & q) != 0
            swap = torch.where(on, torch.zeros_like(x[0]), (x[0] ^ x[i]) & p)
            x[0] = torch.where(on, x[0] ^ p, x[0] ^ swap)
            if i:
                x[i] = x[i] ^ swap
        q >>= 1
    # Gray-encode across axes, then undo the Gray code along the levels.
    for i in range(1, 3):
        x[i] = x[i] ^ x[i - 1]
    t = torch.zeros_like(x[0])
    q = 1 << (depth - 1)
    while q > 1:
        t = torch.where((x[2] & q) != 0, t ^ (q - 1), t)
        q >>= 1
    x = [xi ^ t for xi in x]
    return _interleave(x, depth)


def hilbert_decode(key: Tensor, depth: int) -> Tensor:
    x = _deinterleave(key, depth)
    t = x[2] >> 1
    for i in range(2, 0, -1):
        x[i] = x[i] ^ x[i - 1]
    x[0] = x[0] ^ t
    q = 2
    while q != (2 << (depth - 1)):
        p = q - 1
        for i in range(2, -1, -1):
            on = (x[i] & q) != 0
            swap = torch.where(on, torch.zeros_like(x[0]), (x[0] ^ x[i]) & p)
            x[0] = torch.where(on, x[0] ^ p, x[0] ^ swap)
            if i:
                x[i] = x[i] ^ swap
        q <<= 1
    return torch.stack(x, dim=1)


def _interleave(x: list[Tensor], depth: int) -> Tensor:
    """Transposed Hilbert form -> index: level ``bit`` of axis a goes to bit ``3*bit + 2 - a``."""
    key = torch.zeros_like(x[0])
    for bit in range(depth):
        for axis in range(3):
            key |= ((x[axis] >> bit) & 1) << (3 * bit + 2 - axis)
    return key


def _deinterleave(key: Tensor, depth: int) -> list[Tensor]:
    return list(z_order_decode(key, depth).unbind(1))


def encode(grid_coord: Tensor, batch: Tensor, depth: int, order: str) -> Tensor:
    """Batched code ``batch << 3*depth | key`` of each point for one order."""
    if order not in ORDERS:
        raise ValueError(f"unknown serialization order '{order}'; choose from {', '.join(ORDERS)}")
    if order.endswith("-trans"):
        grid_coord = grid_coord[:, _SWAP_XY]
    key = (z_order_encode if order.startswith("z") else hilbert_encode)(grid_coord, depth)
    return batch.long() << (3 * depth) | key


def decode(code: Tensor, depth: int, order: str) -> tuple[Tensor, Tensor]:
    """Inverse of :func:`encode`: ``(grid_coord (N, 3), batch (N,))``."""
    if order not in ORDERS:
        raise ValueError(f"unknown serialization order '{order}'; choose from {', '.join(ORDERS)}")
    key = code & ((1 << (3 * depth)) - 1)
    grid = (z_order_decode if order.startswith("z") else hilbert_decode)(key, depth)
    if order.endswith("-trans"):
        grid = grid[:, _SWAP_XY]
    return grid, code >> (3 * depth)
