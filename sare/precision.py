"""Numeric precision of training and inference: ``fp32 | bf16 | fp16`` (``train.precision``,
``eval.precision``), through torch autocast on CUDA and CPU.

Under autocast, matmuls and convolutions run in the low-precision type while reductions, losses
and the weights stay fp32 (torch's per-op policy). fp16's narrow range needs loss scaling in
training: :func:`grad_scaler` is enabled for it only. bf16 has fp32's range and needs none.
"""

from __future__ import annotations

from contextlib import AbstractContextManager

import torch
import torch.nn.functional as F
from torch import Tensor

from sare.errors import ConfigError, close_match

DTYPES: dict[str, torch.dtype] = {"fp32": torch.float32, "bf16": torch.bfloat16, "fp16": torch.float16}


def check_precision(precision: str, key: str) -> str:
    """``precision`` if it is a known value, else a one-line :class:`ConfigError` naming ``key``."""
    if precision not in DTYPES:
        raise ConfigError(f"{key}: '{precision}' is not a precision ({', '.join(DTYPES)}).{close_match(precision, DTYPES)}")
    return precision


def autocast(precision: str, device: torch.device | str) -> AbstractContextManager[None]:
    """Context manager running the enclosed forward passes in ``precision`` on ``device``'s type
    (a no-op for ``fp32``). Wrap the forward pass only, not ``backward()``."""
    device_type = torch.device(device).type
    check_precision(precision, "precision")
    if precision == "bf16" and device_type == "cuda" and not torch.cuda.is_bf16_supported():
        raise ConfigError("precision bf16: this GPU has no bfloat16 (before Ampere); set train.precision / eval.precision to fp16 or fp32")
    return torch.autocast(device_type, dtype=DTYPES[precision], enabled=precision != "fp32")


def grad_scaler(precision: str, device: torch.device | str) -> torch.amp.GradScaler:
    """Dynamic loss scaling, enabled for ``fp16`` only (a pass-through otherwise)."""
    return torch.amp.GradScaler(torch.device(device).type, enabled=check_precision(precision, "precision") == "fp16")


def attention(q: Tensor, k: Tensor, v: Tensor, attn_mask: Tensor | None = None, dropout_p: float = 0.0) -> Tensor:
    """``F.scaled_dot_product_attention``, except on CPU when autograd will differentiate it in half
    precision (a bf16 / fp16 input, or CPU autocast on): then computed in fp32 and cast to that
    type. PyTorch's CPU flash-attention backward runs about 7x slower in bf16 than in fp32
    (``benchmarks/README.md``, mixed-precision training); its forward is fast in bf16, so
    inference keeps it."""
    if q.device.type == "cpu" and torch.is_grad_enabled() and any(x.requires_grad for x in (q, k, v)):
        half = torch.get_autocast_dtype("cpu") if torch.is_autocast_enabled("cpu") else next(
            (x.dtype for x in (q, k, v) if x.dtype in (torch.bfloat16, torch.float16)), None)
        if half is not None:
            with torch.autocast("cpu", enabled=False):  # CPU autocast would cast the inputs back to half precision
                out = F.scaled_dot_product_attention(q.float(), k.float(), v.float(), attn_mask=attn_mask, dropout_p=dropout_p)
            return out.to(half)
    return F.scaled_dot_product_attention(q, k, v, attn_mask=attn_mask, dropout_p=dropout_p)
