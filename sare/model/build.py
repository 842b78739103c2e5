"""Recipe -> model: the one place where the ``model`` section becomes objects."""

from __future__ import annotations

from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf

from sare.errors import ConfigError
from sare.model.sare_gen import SAReGen
from sare.recipe_slots import head_nodes
from sare.registry import Registry


def build_model(model: DictConfig | dict[str, Any], registry: Registry, timestep: str = "uniform") -> SAReGen:
    """Build SARe-Gen from a recipe's ``model`` section."""
    cfg = OmegaConf.create(model) if isinstance(model, dict) else model
    encoder = registry.build("encoder", cfg.encoder, key="model.encoder")
    backbone = registry.build("backbone", cfg.backbone, key="model.backbone")
    heads = {}
    for i, node in enumerate(head_nodes(OmegaConf.to_container(cfg.heads, resolve=True))):
        head = registry.build("head", node, key=f"model.heads.{i}", width=backbone.width)
        if head.target in heads:
            raise ConfigError(f"model.heads lists two heads for '{head.target}'")
        heads[head.target] = head
    node = cfg.get("surface_head")
    surface = None
    if node is not None:
        with torch.random.fork_rng():  # its initial weights leave the flow's untouched
            surface = registry.build("surface_head", node, key="model.surface_head")
    try:
        return SAReGen(encoder=encoder, backbone=backbone, heads=heads, head_layer=int(cfg.head_layer), max_parts=int(cfg.max_parts),
                       fourier_freqs=int(cfg.fourier_freqs), timestep=timestep, prediction=str(cfg.get("prediction", "velocity")),
                       head_time=cfg.get("head_time"), surface_head=surface)
    except ValueError as exc:
        raise ConfigError(f"model: {exc}") from None
