"""Checkpoints: safetensors weights (+ optimizer moments) and a small JSON of training state,
written atomically (temporary directory, then rename) so an interruption never leaves a torn one.
Written files and folders get the permissions the umask gives any other (not ``mkstemp``'s 0600),
so labmates can read results on a shared machine. Temporaries end in ``.tmp``;
:func:`recover_training` finishes or discards what an interrupted save left behind.

``model.safetensors`` carries the model recipe in its metadata (key ``sare.model``), so
``sare assemble --checkpoint model.safetensors`` can rebuild the architecture.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file
from torch import nn

from sare.errors import SareError
from sare.paths import honour_umask

META_KEY = "sare.model"
#: metadata every model checkpoint carries (what ``sare assemble`` and the eval stage read)
REQUIRED_META = {
    "model": ("encoder", "backbone", "heads", "head_layer", "max_parts", "fourier_freqs"),
    "data": ("queries", "dense_per_query", "min_dense", "allocator", "frac_tau"),
    "sampler": (),
}
TMP_SUFFIX = ".tmp"


def _replace_with(path: Path, write: Callable[[str], None]) -> None:
    """``write(tmp)`` a temporary beside ``path``, give it the umask's mode, rename it to ``path``;
    a failure removes the temporary."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=TMP_SUFFIX)
    os.close(fd)
    try:
        write(tmp)
        honour_umask(tmp)  # mkstemp (and safetensors) create files 0600
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_text(path: Path, text: str) -> None:
    _replace_with(path, lambda tmp: Path(tmp).write_text(text))


def save_weights(path: Path, model: nn.Module, meta: dict[str, Any]) -> None:
    """Write model weights with the model recipe in the metadata (atomically)."""
    state = {k: v.detach().contiguous().cpu() for k, v in model.state_dict().items()}
    _replace_with(path, lambda tmp: save_file(state, tmp, metadata={META_KEY: json.dumps(meta)}))


def read_weights(path: Path) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    if not path.is_file():
        raise SareError(f"checkpoint not found: {path}")
    try:
        from safetensors import safe_open

        with safe_open(str(path), framework="pt") as fh:
            meta = fh.metadata() or {}
        state = load_file(str(path))
    except (SafetensorError, OSError) as exc:
        raise SareError(f"{path}: not a safetensors checkpoint ({exc})") from None
    if META_KEY not in meta:
        raise SareError(f"{path}: no '{META_KEY}' metadata; was it written by `sare run`?")
    return state, _parse_meta(path, meta[META_KEY])


def _parse_meta(path: Path, text: str) -> dict[str, Any]:
    try:
        meta = json.loads(text)
    except json.JSONDecodeError as exc:
        raise SareError(f"{path}: '{META_KEY}' metadata is not valid JSON ({exc}); retrain or re-export it with `sare run`") from None
    if not isinstance(meta, dict):
        raise SareError(f"{path}: '{META_KEY}' metadata must be a JSON object; retrain or re-export it with `sare run`")
    missing = [k for k in REQUIRED_META if not isinstance(meta.get(k), dict)]
    missing += [f"{k}.{sub}" for k, subs in REQUIRED_META.items() if k not in missing for sub in subs if sub not in meta[k]]
    if missing:
        raise SareError(f"{path}: '{META_KEY}' metadata lacks {', '.join(missing)}; was it written by `sare run`?")
    return meta


def save_training(directory: Path, model: nn.Module, optimizer: torch.optim.Optimizer, state: dict[str, Any], meta: dict[str, Any]) -> None:
    """Write ``directory/{model.safetensors, optimizer.safetensors, state.json}`` atomically."""
    directory.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=directory.parent, prefix=f".{directory.name}.", suffix=TMP_SUFFIX))
    honour_umask(tmp, directory=True)
    save_weights(tmp / "model.safetensors", model, meta)
    opt_tensors, opt_meta = _flatten_optimizer(optimizer.state_dict())
    save_file(opt_tensors, str(tmp / "optimizer.safetensors"))
    honour_umask(tmp / "optimizer.safetensors")
    atomic_write_text(tmp / "state.json", json.dumps({**state, "optimizer": opt_meta}, indent=1))
    old = _old(directory)
    shutil.rmtree(old, ignore_errors=True)  # left by a kill after the last save's second rename
    if directory.exists():
        os.replace(directory, old)
    os.replace(tmp, directory)  # a kill before this leaves only `old`: recover_training restores it
    shutil.rmtree(old, ignore_errors=True)


def _old(directory: Path) -> Path:
    return directory.with_name(f".{directory.name}.old")


def recover_training(directory: Path) -> None:
    """Undo what an interrupted :func:`save_training` (or atomic write) left in ``directory``'s parent:
    restore ``.<name>.old`` when the kill fell between the two renames, drop it otherwise, and remove
    temporaries. Call it with the training directory locked (no concurrent writer)."""
    old = _old(directory)
    if old.is_dir() and not directory.is_dir():
        os.replace(old, directory)
    shutil.rmtree(old, ignore_errors=True)
    for tmp in directory.parent.glob(f".*{TMP_SUFFIX}"):
        if tmp.is_dir():
            shutil.rmtree(tmp, ignore_errors=True)
        else:
            tmp.unlink(missing_ok=True)


def load_training(directory: Path, model: nn.Module, optimizer: torch.optim.Optimizer) -> dict[str, Any]:
    state, _ = read_weights(directory / "model.safetensors")
    model.load_state_dict(state)
    info = json.loads((directory / "state.json").read_text())
    optimizer.load_state_dict(_unflatten_optimizer(load_file(str(directory / "optimizer.safetensors")), info.pop("optimizer")))
    return info


def _flatten_optimizer(sd: dict[str, Any]) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    tensors, scalars = {}, {}
    for pid, pstate in sd["state"].items():
        for key, value in pstate.items():
            if torch.is_tensor(value):
                tensors[f"{pid}.{key}"] = value.contiguous()
            else:
                scalars[f"{pid}.{key}"] = value
    return tensors, {"param_groups": sd["param_groups"], "scalars": scalars}


def _unflatten_optimizer(tensors: dict[str, torch.Tensor], meta: dict[str, Any]) -> dict[str, Any]:
    state: dict[int, dict[str, Any]] = {}
    for name, value in [*tensors.items(), *meta["scalars"].items()]:
        pid, key = name.split(".", 1)
        state.setdefault(int(pid), {})[key] = value
    return {"state": state, "param_groups": meta["param_groups"]}
