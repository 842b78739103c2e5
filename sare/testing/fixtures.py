"""Small fractured objects made by the project's own generator (no downloads), and the pytest
fixtures the conformance tests (and the repository's tests) build on them."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sare.batch import QueryBatch
from sare.data.preprocess import pose_object, sample_object
from sare.data.sample import Sample, collate
from sare.fragments import Fragment, FragmentSet
from sare.plugins import load_plugins
from sare.registry import Registry


def fractured(registry: Registry, family: str = "box", pieces: int = 3, seed: int = 0, fracturer: str = "planar") -> FragmentSet:
    """A procedural shape broken into ``pieces`` fragments, in the assembled frame."""
    from sare.data.shapes import make_shape

    mesh = make_shape(family, np.random.default_rng(seed))
    parts = registry.build("fracturer", {"name": fracturer}, key="test").fracture(mesh, pieces, seed)
    frags = [Fragment(f"piece_{i}", np.asarray(p.vertices, float), np.asarray(p.faces, np.int64)) for i, p in enumerate(parts)]
    return FragmentSet(f"{family}_{seed}", frags, np.tile(np.eye(4), (len(frags), 1, 1)))


def make_batch(registry: Registry, objects: list[FragmentSet], queries: int = 96, seed: int = 0, canonical: str = "none") -> tuple[list[Sample], QueryBatch]:
    """The objects sampled and posed as training does (free fragments randomly rotated), collated."""
    alloc = registry.build("allocator", {"name": "area", "min_per_part": 8}, key="test")
    samples = []
    for i, fs in enumerate(objects):
        obj = sample_object(fs, alloc, queries, np.random.default_rng([seed, i]), dense_per_query=3)
        samples.append(pose_object(obj, np.random.default_rng([seed, i, 1]), canonical=canonical))
    return samples, collate(samples)


@pytest.fixture(scope="session")
def objects() -> list[FragmentSet]:
    """A box in 3 pieces, a vase in 2, a blob in 4."""
    registry = load_plugins().registry
    return [fractured(registry, fam, k, seed) for seed, (fam, k) in enumerate([("box", 3), ("vase", 2), ("blob", 4)])]


@pytest.fixture(scope="session")
def batch_and_samples(objects: list[FragmentSet]) -> tuple[list[Sample], QueryBatch]:
    return make_batch(load_plugins().registry, objects)


@pytest.fixture
def batch(batch_and_samples: tuple[list[Sample], QueryBatch]) -> QueryBatch:
    return batch_and_samples[1]


@pytest.fixture(autouse=True)
def seeded() -> None:
    """Every test starts from torch's seed 0."""
    torch.manual_seed(0)
