"""Training checkpoints: model weights (:mod:`sare.model.checkpoint`), optimizer moments and a
small JSON of training state, written atomically (temporary directory, then rename) so an
interruption never leaves a torn one. Written files and folders get the permissions the umask gives
any other (not ``mkdtemp``'s 0700), so labmates can read results on a shared machine; temporaries
end in ``.tmp`` and :func:`recover_training` finishes or discards what an interrupted save left.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file
from torch import nn

from sare.atomic import TMP_SUFFIX, atomic_write_text
from sare.model.checkpoint import read_weights, save_weights
from sare.paths import honour_umask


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
