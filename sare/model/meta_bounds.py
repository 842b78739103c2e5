"""Bounds on a checkpoint's model metadata from the tensors the file holds, checked before the
architecture is built: the build, even on the ``meta`` device, costs time per layer, so a crafted
``num_layers: 100000`` must be refused from the file's own contents, in one line naming the key.

Two rules, each necessary for the weights to fit the metadata (a genuine checkpoint never fails
them):

- a layer count (:data:`COUNT_KEYS`) is at most the widest stack of indexed children
  (``layers.0`` ... ``layers.N``, ``block0`` ... ``blockN``) under its section's tensors, since each
  layer holds at least one tensor;
- a size (:data:`SIZE_KEYS`) is at most the largest dimension of its section's tensors, since a
  width, a head count (a divisor of the width), a hidden size, a frequency count or
  ``max_parts`` each shapes at least one dimension at least as large.

Keys of plugins that neither table names are bounded while the model is built:
:func:`tensor_budget` stops a build that registers far more tensors than the file holds.
"""

from __future__ import annotations

import re
import threading
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import torch
from torch.nn.modules import module as torch_module

from sare.errors import SareError

#: keys that count the layers (or, as lists, the layers per stage) of a stack
COUNT_KEYS = frozenset({"num_layers", "layers", "depth", "enc_depths", "dec_depths"})
#: keys whose value shapes a tensor dimension at least as large as itself
SIZE_KEYS = frozenset({"width", "heads", "hidden", "time_dim", "embed_dim", "ff_mult", "num_freqs", "fourier_freqs",
                       "max_parts", "latent_dim", "enc_channels", "dec_channels", "enc_num_head", "dec_num_head"})

_INDEXED = re.compile(r"^(\D*?)(\d+)$")  # "0" (a ModuleList/Sequential child) or "block3" (a named stage)


def widest_stack(names: list[str]) -> int:
    """The largest number of indexed siblings (``x.0``, ``x.1``, ... or ``x.block0``, ...) in ``names``."""
    children: dict[tuple[str, str], set[str]] = {}
    for name in names:
        parts = name.split(".")
        for i, part in enumerate(parts[:-1]):  # the last part names a tensor, not a child
            match = _INDEXED.match(part)
            if match:
                children.setdefault((".".join(parts[:i]), match.group(1)), set()).add(match.group(2))
    return max((len(v) for v in children.values()), default=0)


def _ints(value: Any) -> list[int]:
    """The integers a metadata value gives (a list's entries, its length too), bools excluded."""
    if isinstance(value, bool):
        return []
    if isinstance(value, int):
        return [value]
    if isinstance(value, list) and all(isinstance(v, int) and not isinstance(v, bool) for v in value):
        return [*value, len(value)]
    return []


def _settings(node: Any, key: str) -> Iterator[tuple[str, str, Any]]:
    """``(dotted key, last name, value)`` of every setting under a metadata node."""
    if isinstance(node, Mapping):
        items: Any = node.items()
    elif isinstance(node, list) and not _ints(node):
        items = enumerate(node)
    else:
        return
    for name, value in items:
        dotted = f"{key}.{name}"
        yield dotted, str(name), value
        yield from _settings(value, dotted)


def check_bounds(path: Path, state: Mapping[str, torch.Tensor], model: Mapping[str, Any]) -> None:
    """Refuse layer counts and sizes in ``model`` (the metadata's model section) that the tensors
    in ``state`` cannot hold, naming the first such key."""
    for section, node in model.items():
        prefix = f"{section}."
        names = [k for k in state if k.startswith(prefix)] if isinstance(node, (Mapping, list)) else list(state)
        largest = max((max(state[k].shape, default=1) for k in names), default=0)
        stack = widest_stack(names)
        where = f"the file's tensors under '{prefix}'" if isinstance(node, (Mapping, list)) else "the file's tensors"
        for key, name, value in _settings({section: node}, "model"):
            if name in COUNT_KEYS and any(v > stack for v in _ints(value)):
                raise SareError(f"{path}: metadata key '{key}' is {value}, but the file holds at most {stack} stacked layers "
                                f"under '{prefix}'; was the metadata edited? Re-export the checkpoint with `sare run`")
            if name in SIZE_KEYS and any(v > largest for v in _ints(value)):
                raise SareError(f"{path}: metadata key '{key}' is {value}, larger than any dimension of {where} "
                                f"({largest}); was the metadata edited? Re-export the checkpoint with `sare run`")


class BudgetExceeded(Exception):
    """A build registered more tensors than :func:`tensor_budget` allows."""


@contextmanager
def tensor_budget(limit: int) -> Iterator[None]:
    """Raise :class:`BudgetExceeded` inside a build (on this thread) once it registers more than
    ``limit`` parameters and buffers: it cannot match a file holding far fewer, and stopping it
    early keeps its cost proportional to the file."""
    owner, count = threading.get_ident(), [0]

    def tally(*_: Any) -> None:
        if threading.get_ident() == owner:
            count[0] += 1
            if count[0] > limit:
                raise BudgetExceeded(limit)

    handles = [torch_module.register_module_parameter_registration_hook(tally),
               torch_module.register_module_buffer_registration_hook(tally)]
    try:
        yield
    finally:
        for handle in handles:
            handle.remove()


def largest_setting(model: Mapping[str, Any]) -> tuple[str, int] | None:
    """The metadata key with the largest integer, the likely crafted one when a build overruns."""
    found = [(max(_ints(value)), key) for key, _, value in _settings(model, "model") if _ints(value)]
    return (max(found)[1], max(found)[0]) if found else None
