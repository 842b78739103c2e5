"""Shared fixtures: the plugin registry and small fractured objects made by the project's own
generator (no downloads)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sare.data.preprocess import pose_object, sample_object
from sare.data.sample import collate
from sare.fragments import Fragment, FragmentSet
from sare.plugins import Plugins, load_plugins
from sare.registry import Registry


@pytest.fixture
def plugins() -> Plugins:
    """A fresh plugin manager and registry for each test (nothing registered leaks between tests)."""
    return load_plugins()


@pytest.fixture
def registry(plugins: Plugins) -> Registry:
    return plugins.registry


def fractured(registry: Registry, family: str = "box", pieces: int = 3, seed: int = 0, fracturer: str = "planar") -> FragmentSet:
    """A procedural shape broken into ``pieces`` fragments, in the assembled frame."""
    from sare.data.shapes import make_shape

    mesh = make_shape(family, np.random.default_rng(seed))
    parts = registry.build("fracturer", {"name": fracturer}, key="test").fracture(mesh, pieces, seed)
    frags = [Fragment(f"piece_{i}", np.asarray(p.vertices, float), np.asarray(p.faces, np.int64)) for i, p in enumerate(parts)]
    return FragmentSet(f"{family}_{seed}", frags, np.tile(np.eye(4), (len(frags), 1, 1)))


@pytest.fixture(scope="session")
def objects() -> list[FragmentSet]:
    registry = load_plugins().registry
    return [fractured(registry, fam, k, seed) for seed, (fam, k) in enumerate([("box", 3), ("vase", 2), ("blob", 4)])]


def make_batch(registry: Registry, objects: list[FragmentSet], queries: int = 96, seed: int = 0, canonical: str = "none"):
    alloc = registry.build("allocator", {"name": "area", "min_per_part": 8}, key="test")
    samples = []
    for i, fs in enumerate(objects):
        obj = sample_object(fs, alloc, queries, np.random.default_rng([seed, i]), dense_per_query=3)
        samples.append(pose_object(obj, np.random.default_rng([seed, i, 1]), canonical=canonical))
    return samples, collate(samples)


@pytest.fixture(scope="session")
def batch_and_samples(objects):
    return make_batch(load_plugins().registry, objects)


@pytest.fixture
def batch(batch_and_samples):
    return batch_and_samples[1]


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


def tiny_model(registry: Registry, heads: list[str]):
    """A randomly initialised, tiny SARe-Gen (seeded) with the given structure heads, in eval mode."""
    import torch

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
