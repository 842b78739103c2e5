"""Model checkpoints: ``model.safetensors`` with the model recipe in its metadata (key
``sare.model``), so ``sare assemble --checkpoint model.safetensors`` and the eval stage can rebuild
the architecture (:func:`load_checkpoint`). Written atomically (:mod:`sare.atomic`)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file
from torch import nn

from sare import __version__
from sare.atomic import write_atomically
from sare.errors import SareError
from sare.model.build import build_model
from sare.model.meta_bounds import BudgetExceeded, check_bounds, largest_setting, tensor_budget
from sare.registry import Registry

META_KEY = "sare.model"
#: metadata every model checkpoint carries (what ``sare assemble`` and the eval stage read): the model
#: and its data preprocessing only; how it is run is a run's ``eval`` settings (``resolved.yaml``)
REQUIRED_META = {
    "model": ("encoder", "backbone", "heads", "head_layer", "max_parts", "fourier_freqs"),
    "data": ("queries", "dense_per_query", "min_dense", "allocator", "frac_tau"),
}


def checkpoint_meta(recipe: DictConfig) -> dict[str, Any]:
    """What a checkpoint needs to rebuild its model and preprocess inputs like its training data
    (how it is run lives in a run's ``resolved.yaml``: :class:`sare.settings.InferenceSettings`)."""
    d = recipe.data
    return {
        "model": OmegaConf.to_container(recipe.model, resolve=True),
        "timestep": str(recipe.train.timestep),
        "data": {"queries": int(d.queries), "dense_per_query": int(d.dense_per_query), "min_dense": int(d.min_dense),
                 "allocator": OmegaConf.to_container(d.allocator, resolve=True) if isinstance(d.allocator, DictConfig) else d.allocator,
                 "max_parts": int(d.max_parts), "frac_tau": d.frac_tau,
                 "contact_min_queries": int(d.contact_min_queries), "canonical": str(d.canonical),
                 "part_rotation": bool(d.part_rotation)},
        "sare_version": __version__,
    }


def save_weights(path: Path, model: nn.Module, meta: dict[str, Any]) -> None:
    """Write model weights with the model recipe in the metadata (atomically)."""
    state = {k: v.detach().contiguous().cpu() for k, v in model.state_dict().items()}
    write_atomically(path, lambda tmp: save_file(state, tmp, metadata={META_KEY: json.dumps(meta)}))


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


def check_shapes(path: Path, state: dict[str, torch.Tensor], meta: dict[str, Any], registry: Registry) -> None:
    """The architecture the metadata describes must hold exactly the tensors the file holds, shape
    for shape. Its layer counts and sizes are first bounded by the file's tensors
    (:mod:`sare.model.meta_bounds`), then it is built on the ``meta`` device (no memory) under a
    tensor budget, so crafted values (``width: 200000``, ``num_layers: 100000``) are a one-line
    error instead of a 160 GB allocation or an hour-long build."""
    check_bounds(path, state, meta["model"])
    limit = 2 * len(state) + 64  # a build's own tensors, non-persistent buffers included, with room to spare
    try:
        with torch.device("meta"), tensor_budget(limit):
            skeleton = build_model(meta["model"], registry, timestep=meta.get("timestep", "uniform"))
    except BudgetExceeded:
        largest = largest_setting(meta["model"])
        hint = f" (its largest setting: '{largest[0]}' = {largest[1]})" if largest else ""
        raise SareError(f"{path}: the model in its metadata registers more than {limit} tensors, the file holds {len(state)}"
                        f"{hint}; was the metadata edited?") from None
    except SareError as exc:
        raise SareError(f"{path}: the model in its metadata cannot be built ({exc})") from None
    except (RuntimeError, ValueError, TypeError, OverflowError, MemoryError) as exc:  # e.g. a size whose storage overflows
        first = (str(exc).splitlines() or [""])[0]
        raise SareError(f"{path}: the model in its metadata cannot be built ({type(exc).__name__}: {first}); "
                        "was the metadata edited?") from None
    expected = {k: tuple(v.shape) for k, v in skeleton.state_dict().items()}
    found = {k: tuple(v.shape) for k, v in state.items()}
    missing, extra = sorted(set(expected) - set(found)), sorted(set(found) - set(expected))
    wrong = [k for k in expected if k in found and expected[k] != found[k]]
    if missing or extra or wrong:
        first = (f"'{wrong[0]}' is {list(found[wrong[0]])} in the file, {list(expected[wrong[0]])} in the metadata" if wrong
                 else f"tensor '{missing[0]}' missing" if missing else f"unexpected tensor '{extra[0]}'")
        raise SareError(f"{path}: weights do not match the architecture in its metadata ({len(wrong)} shapes differ, {len(missing)} tensors "
                        f"missing, {len(extra)} unexpected; {first}); was the metadata edited?")


def load_checkpoint(path: Path, registry: Registry, device: torch.device | str = "cpu") -> tuple[nn.Module, dict[str, Any]]:
    """Rebuild a model from ``model.safetensors`` (architecture from its metadata), in eval mode."""
    state, meta = read_weights(Path(path))
    check_shapes(path, state, meta, registry)
    model = build_model(meta["model"], registry, timestep=meta.get("timestep", "uniform"))
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        first = str(exc).splitlines()[1].strip() if len(str(exc).splitlines()) > 1 else str(exc)
        raise SareError(f"{path}: weights do not match the architecture in its metadata ({first})") from None
    return model.to(device).eval(), meta
