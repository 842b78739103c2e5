"""Reading flat state dicts from weight files (``.safetensors`` or ``torch.save``, weights only)."""

from __future__ import annotations

from pathlib import Path

import torch
from torch import Tensor

from sare.errors import ConfigError


def read_state_dict(path: str | Path, what: str = "weights") -> dict[str, Tensor]:
    """A flat state dict; unwraps ``{"state_dict": ...}`` / ``{"model": ...}`` checkpoints."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{what} file not found: {path}")
    if path.suffix == ".safetensors":
        from safetensors.torch import load_file

        return load_file(str(path))
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # unpickling fails in many ways; all mean "not a weights file"
        raise ConfigError(f"{path}: not a readable {what} file ({type(exc).__name__}: {exc})") from None
    for key in ("state_dict", "model"):
        if isinstance(obj, dict) and isinstance(obj.get(key), dict):
            obj = obj[key]
    if not isinstance(obj, dict):
        raise ConfigError(f"{path}: holds a {type(obj).__name__}, not a state dict")
    return obj
