"""Loading Pointcept PTv3 weights: ``.pth`` (pickled dict) or ``.safetensors``.

Accepted layouts: a bare ``PT-v3m1`` state dict (``embedding.stem.conv.weight`` ...), a
segmentor / classifier state dict whose backbone keys start with ``backbone.`` (other keys such
as ``seg_head.*`` are dropped), any of these under ``module.`` (DDP) and/or inside a
``{"state_dict": ...}`` or ``{"model": ...}`` checkpoint.
"""

from __future__ import annotations

from torch import Tensor, nn

from sare.errors import ConfigError

PREFIXES = ("module.", "backbone.")


def strip_prefixes(state: dict[str, Tensor]) -> dict[str, Tensor]:
    """Remove ``module.`` / ``backbone.`` prefixes, keeping only backbone keys if any are prefixed."""
    for prefix in PREFIXES:
        if any(k.startswith(prefix) for k in state):
            state = {k[len(prefix) :]: v for k, v in state.items() if k.startswith(prefix)}
    return state


def load_strict(module: nn.Module, state: dict[str, Tensor], source: str) -> None:
    """``load_state_dict(strict=True)`` with one-line ConfigErrors naming the offending key."""
    state = strip_prefixes(state)
    own = module.state_dict()
    for key, value in state.items():
        if key in own and tuple(own[key].shape) != tuple(value.shape):
            raise ConfigError(
                f"{source}: '{key}' has shape {tuple(value.shape)} but the ptv3 encoder expects "
                f"{tuple(own[key].shape)}; match the encoder's channels/depths/heads to the checkpoint"
            )
    missing = [k for k in own if k not in state]
    unexpected = [k for k in state if k not in own]
    if missing or unexpected:
        parts = []
        if missing:
            parts.append(f"missing {len(missing)} keys (first '{missing[0]}')")
        if unexpected:
            parts.append(f"unexpected {len(unexpected)} keys (first '{unexpected[0]}')")
        raise ConfigError(
            f"{source}: {' and '.join(parts)}; is it a PT-v3m1 checkpoint of this configuration?"
        )
    module.load_state_dict(state, strict=True)
