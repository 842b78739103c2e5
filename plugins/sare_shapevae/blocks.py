"""Attention blocks with the parameter names and head-major q/kv/qkv packing of the public
Hunyuan3D-2 ShapeVAE checkpoints (so their ``encoder.*`` weights load strictly)."""

from __future__ import annotations

import torch.nn.functional as F
from torch import Tensor, nn

from sare.precision import attention


class _QKNorm(nn.Module):
    def __init__(self, head_dim: int, qk_norm: bool):
        super().__init__()
        self.q_norm = nn.LayerNorm(head_dim, eps=1e-6) if qk_norm else nn.Identity()
        self.k_norm = nn.LayerNorm(head_dim, eps=1e-6) if qk_norm else nn.Identity()

    def forward(self, q: Tensor, k: Tensor, v: Tensor, mask: Tensor | None) -> Tensor:
        # q: (B, Lq, H, D), k/v: (B, Lk, H, D) -> (B, Lq, H*D)
        q, k = self.q_norm(q), self.k_norm(k)
        out = attention(q.transpose(1, 2), k.transpose(1, 2), v.transpose(1, 2), attn_mask=mask)
        return out.transpose(1, 2).flatten(2)


class MLP(nn.Module):
    def __init__(self, width: int, expand: int = 4):
        super().__init__()
        self.c_fc = nn.Linear(width, width * expand)
        self.c_proj = nn.Linear(width * expand, width)

    def forward(self, x: Tensor) -> Tensor:
        return self.c_proj(F.gelu(self.c_fc(x)))


class CrossAttention(nn.Module):
    def __init__(self, width: int, heads: int, qkv_bias: bool, qk_norm: bool):
        super().__init__()
        self.heads = heads
        self.c_q = nn.Linear(width, width, bias=qkv_bias)
        self.c_kv = nn.Linear(width, 2 * width, bias=qkv_bias)
        self.c_proj = nn.Linear(width, width)
        self.attention = _QKNorm(width // heads, qk_norm)

    def forward(self, x: Tensor, data: Tensor, mask: Tensor | None) -> Tensor:
        b, lq, w = x.shape
        q = self.c_q(x).view(b, lq, self.heads, -1)
        kv = self.c_kv(data).view(b, data.shape[1], self.heads, -1)  # head-major [k_h | v_h]
        k, v = kv.split(w // self.heads, dim=-1)
        return self.c_proj(self.attention(q, k, v, mask))


class SelfAttention(nn.Module):
    def __init__(self, width: int, heads: int, qkv_bias: bool, qk_norm: bool):
        super().__init__()
        self.heads = heads
        self.c_qkv = nn.Linear(width, 3 * width, bias=qkv_bias)
        self.c_proj = nn.Linear(width, width)
        self.attention = _QKNorm(width // heads, qk_norm)

    def forward(self, x: Tensor, mask: Tensor | None) -> Tensor:
        b, n, w = x.shape
        qkv = self.c_qkv(x).view(b, n, self.heads, -1)  # head-major [q_h | k_h | v_h]
        q, k, v = qkv.split(w // self.heads, dim=-1)
        return self.c_proj(self.attention(q, k, v, mask))


class ResidualCrossAttentionBlock(nn.Module):
    def __init__(self, width: int, heads: int, qkv_bias: bool, qk_norm: bool):
        super().__init__()
        self.attn = CrossAttention(width, heads, qkv_bias, qk_norm)
        self.ln_1 = nn.LayerNorm(width, eps=1e-6)
        self.ln_2 = nn.LayerNorm(width, eps=1e-6)
        self.ln_3 = nn.LayerNorm(width, eps=1e-6)
        self.mlp = MLP(width)

    def forward(self, x: Tensor, data: Tensor, mask: Tensor | None) -> Tensor:
        x = x + self.attn(self.ln_1(x), self.ln_2(data), mask)
        return x + self.mlp(self.ln_3(x))


class ResidualAttentionBlock(nn.Module):
    def __init__(self, width: int, heads: int, qkv_bias: bool, qk_norm: bool):
        super().__init__()
        self.attn = SelfAttention(width, heads, qkv_bias, qk_norm)
        self.ln_1 = nn.LayerNorm(width, eps=1e-6)
        self.ln_2 = nn.LayerNorm(width, eps=1e-6)
        self.mlp = MLP(width)

    def forward(self, x: Tensor, mask: Tensor | None) -> Tensor:
        x = x + self.attn(self.ln_1(x), mask)
        return x + self.mlp(self.ln_2(x))


class Transformer(nn.Module):
    def __init__(self, width: int, layers: int, heads: int, qkv_bias: bool, qk_norm: bool):
        super().__init__()
        self.resblocks = nn.ModuleList(ResidualAttentionBlock(width, heads, qkv_bias, qk_norm) for _ in range(layers))

    def forward(self, x: Tensor, mask: Tensor | None) -> Tensor:
        for block in self.resblocks:
            x = block(x, mask)
        return x
