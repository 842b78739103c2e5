"""Segment and scatter reductions along dim 0, with or without ``torch_scatter``.

Three entry points, one semantics:

* :func:`segment_csr` -- ``indptr`` of length S+1 starting at 0 (torch_scatter convention);
* :func:`segment_offsets` -- Pointcept end offsets of length S (``offset[-1] == len(src)``, see
  :mod:`sare.batch`);
* :func:`scatter` -- a COO ``index`` (N,) of output rows.

``reduce`` is ``"sum"``, ``"mean"``, ``"max"`` or ``"min"``. An empty segment (or an output row no
element scatters to) is 0 for every reduction and both backends. Gradients flow through ``src``.
Differences that remain between backends: tied maxima/minima share the gradient equally with the
torch backend, while torch_scatter sends it to one element.

The backend is ``backend=`` if given, else ``$SARE_SCATTER_BACKEND``, else ``"auto"``
(torch_scatter when importable, torch-native ops otherwise).
"""

from __future__ import annotations

import os
from functools import lru_cache
from types import ModuleType

import torch
from torch import Tensor

from sare.errors import ConfigError

REDUCTIONS = ("sum", "mean", "max", "min")
BACKENDS = ("auto", "torch", "torch_scatter")
ENV_VAR = "SARE_SCATTER_BACKEND"


@lru_cache(maxsize=1)
def _torch_scatter_module() -> ModuleType | None:
    try:
        import torch_scatter
    except ImportError:
        return None
    return torch_scatter


def torch_scatter_available() -> bool:
    return _torch_scatter_module() is not None


def resolve_backend(backend: str | None = None) -> str:
    """``"torch"`` or ``"torch_scatter"``, from the argument, the env var, or availability."""
    choice = backend if backend is not None else os.environ.get(ENV_VAR, "auto")
    if choice not in BACKENDS:
        source = "backend=" if backend is not None else f"${ENV_VAR}="
        raise ConfigError(f"scatter {source}'{choice}' is not one of {', '.join(BACKENDS)}")
    if choice == "auto":
        return "torch_scatter" if torch_scatter_available() else "torch"
    if choice == "torch_scatter" and not torch_scatter_available():
        raise ConfigError(
            "scatter backend 'torch_scatter' requested but torch_scatter is not importable; "
            "install it with `pip install --no-build-isolation torch-scatter` or use backend 'torch'"
        )
    return choice


def _check_reduce(reduce: str) -> None:
    if reduce not in REDUCTIONS:
        raise ValueError(f"reduce='{reduce}' is not one of {', '.join(REDUCTIONS)}")


def segment_csr(src: Tensor, indptr: Tensor, reduce: str = "sum", backend: str | None = None) -> Tensor:
    """Reduce ``src[indptr[i]:indptr[i+1]]`` along dim 0 for each segment i: (S, *src.shape[1:])."""
    _check_reduce(reduce)
    indptr = indptr.to(device=src.device, dtype=torch.long)
    if resolve_backend(backend) == "torch_scatter":
        return _torch_scatter_module().segment_csr(src, indptr, reduce=reduce)
    if not src.is_floating_point():
        counts = torch.diff(indptr)
        index = torch.repeat_interleave(torch.arange(counts.numel(), device=src.device), counts)
        return _scatter_torch(src, index, counts.numel(), reduce)
    out = torch.segment_reduce(src, reduce, offsets=indptr, axis=0)
    if reduce == "sum":
        return out
    empty = (torch.diff(indptr) == 0).view(-1, *([1] * (src.dim() - 1)))
    return torch.where(empty, torch.zeros((), dtype=out.dtype, device=out.device), out)


def segment_offsets(src: Tensor, offset: Tensor, reduce: str = "sum", backend: str | None = None) -> Tensor:
    """:func:`segment_csr` with Pointcept end offsets (``offset[i]`` = end of segment i)."""
    indptr = torch.cat([offset.new_zeros(1), offset]).to(device=src.device, dtype=torch.long)
    return segment_csr(src, indptr, reduce, backend)


def scatter(
    src: Tensor,
    index: Tensor,
    dim_size: int | None = None,
    reduce: str = "sum",
    backend: str | None = None,
) -> Tensor:
    """``out[index[j]] = reduce(src[j], ...)`` along dim 0: (dim_size, *src.shape[1:]).

    ``dim_size`` defaults to ``index.max() + 1`` (0 for an empty index).
    """
    _check_reduce(reduce)
    if index.dim() != 1 or index.numel() != src.shape[0]:
        raise ValueError(f"index must be 1-D with {src.shape[0]} entries, got shape {tuple(index.shape)}")
    index = index.to(device=src.device, dtype=torch.long)
    if dim_size is None:
        dim_size = int(index.max()) + 1 if index.numel() else 0
    if resolve_backend(backend) == "torch_scatter":
        return _torch_scatter_module().scatter(src, index, dim=0, dim_size=dim_size, reduce=reduce)
    return _scatter_torch(src, index, dim_size, reduce)


def _scatter_torch(src: Tensor, index: Tensor, dim_size: int, reduce: str) -> Tensor:
    shape = (dim_size, *src.shape[1:])
    if reduce == "sum":
        return src.new_zeros(shape).index_add(0, index, src)
    full_index = index.view(-1, *([1] * (src.dim() - 1))).expand_as(src)
    if reduce == "mean":
        return src.new_zeros(shape).scatter_reduce(0, full_index, src, "mean", include_self=False)
    # Start from the identity of the reduction: with a 0 start, the backward of amax/amin
    # counts the untouched start value as a tie and halves the gradient of a 0-valued extremum.
    info = torch.finfo(src.dtype) if src.is_floating_point() else torch.iinfo(src.dtype)
    start = info.min if reduce == "max" else info.max
    mode = "amax" if reduce == "max" else "amin"
    out = src.new_full(shape, start).scatter_reduce(0, full_index, src, mode, include_self=False)
    empty = (torch.bincount(index, minlength=dim_size) == 0).view(-1, *([1] * (src.dim() - 1)))
    return torch.where(empty, torch.zeros((), dtype=out.dtype, device=out.device), out)
