"""Shared fixtures: the plugin registry and small fractured objects made by the project's own
generator (no downloads)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sare.plugins import Plugins, load_plugins
from sare.registry import Registry
from sare.testing.fixtures import batch, batch_and_samples, fractured, make_batch, objects, seeded  # noqa: F401  (shared with sare.testing)


@pytest.fixture
def plugins() -> Plugins:
    """A fresh plugin manager and registry for each test (nothing registered leaks between tests)."""
    return load_plugins()


@pytest.fixture
def registry(plugins: Plugins) -> Registry:
    return plugins.registry


def tiny_model(registry: Registry, heads: list[str]):
    """A randomly initialised, tiny SARe-Gen (seeded) with the given structure heads, in eval mode."""

    from sare.model.build import build_model

    node = {"encoder": {"name": "shapevae", "width": 32, "heads": 2, "num_layers": 1, "embed_dim": 16, "num_freqs": 4, "checkpoint": None},
            "backbone": {"name": "dit", "width": 32, "num_layers": 2, "heads": 2, "ff_mult": 2}, "heads": heads,
            "head_layer": 1, "max_parts": 8, "fourier_freqs": 4}
    torch.manual_seed(0)
    return build_model(node, registry).eval()


class RecordingRegistrar:
    """A registrar that records what the inference path hands it (``seen``: surfaces, fracture
    and partner probabilities per object) and places only the anchor."""

    def __init__(self) -> None:
        self.seen: list[tuple] = []

    def register(self, surfaces, frac_prob, contact_prob, anchor, fixed=(), seed=0, partner_prob=None):
        from sare.interfaces import Registration

        self.seen.append((surfaces, frac_prob, partner_prob))
        k = len(surfaces)
        placed = np.arange(k) == anchor
        return Registration(np.tile(np.eye(3), (k, 1, 1)), np.zeros((k, 3)), placed, placed.astype(float), [], [[anchor]])
