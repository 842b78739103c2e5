"""The facet prior as a fallback: the registrar reads it only where the heads' assembly is not
confident, and of the two assemblies the one the registrar is more confident of is kept."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import fractured

from sare.interfaces import Registration
from sare.registrar_inputs import facet_field
from sare.settings import FacetPrior


class ScriptedRegistrar:
    """Returns its scripted registrations in turn ("true": the ground-truth poses, "input": the
    input poses), each with the confidence given to every fragment (the anchor 1); records the
    fracture probabilities it saw."""

    def __init__(self, sample, script: list[tuple[str, float]]) -> None:
        anchor = np.linalg.inv(sample.gt_rel[sample.anchor])
        self.true = np.stack([anchor @ g for g in sample.gt_rel])
        self.script, self.seen = list(script), []

    def register(self, surfaces, frac_prob, contact_prob, anchor, fixed=(), seed=0, partner_prob=None):
        self.seen.append([np.asarray(p) for p in frac_prob])
        self.surfaces = surfaces
        poses, confidence = self.script.pop(0)
        k = len(surfaces)
        pose = self.true if poses == "true" else np.tile(np.eye(4), (k, 1, 1))
        confidences = np.where(np.arange(k) == anchor, 1.0, confidence)
        return Registration(pose[:, :3, :3], pose[:, :3, 3], np.ones(k, bool), confidences, [], [list(range(k))])


@pytest.mark.parametrize("script, calls, mask, poses", [
    ([("input", 0.6)], 1, "heads", "input"),                      # confident: the prior is never read
    ([("input", 0.2), ("true", 0.4)], 2, "facet_prior", "true"),  # not confident: the more confident assembly
    ([("true", 0.4), ("input", 0.3)], 2, "heads", "true"),        # ... whichever field gave it
    ([("true", 0.4), ("input", 0.4)], 2, "heads", "true"),        # a tie keeps the heads'
])
def test_fallback_keeps_the_more_confident_assembly(registry, script, calls, mask, poses):
    from sare.data.preprocess import pose_object, sample_object
    from sare.inference import Outcome, Pipeline, register_object

    fs = fractured(registry, "blob", 3, seed=0, fracturer="voronoi")
    alloc = registry.build("allocator", {"name": "area", "min_per_part": 8}, key="test")
    sample = pose_object(sample_object(fs, alloc, 96, np.random.default_rng(0)), np.random.default_rng(1))
    sampler = registry.build("sampler", {"name": "euler", "steps": 2}, key="test")
    registrar = ScriptedRegistrar(sample, script)
    prior = FacetPrior(threshold_deg=15.0, width_deg=2.0, use="fallback", confident=0.5)
    pipeline = Pipeline(sampler, registrar=registrar, points=400, extra=0, facet_prior=prior)
    k, n = len(sample.counts), int(sample.counts.sum())
    outcome = Outcome(np.tile(np.eye(3), (k, 1, 1)), np.zeros((k, 3)), 0.0, 0, frac_prob=np.full(n, 0.3), contact_prob=np.ones((k, k)))
    reg = register_object(pipeline, sample, fs, outcome, seed=0, index=0)
    assert len(registrar.seen) == calls and reg.fracture_mask == mask
    expected = registrar.true if poses == "true" else np.tile(np.eye(4), (k, 1, 1))
    np.testing.assert_allclose(reg.rotations, expected[:, :3, :3], atol=1e-9)
    assert reg.to_dict()["fracture_mask"] == mask
    np.testing.assert_allclose(np.concatenate(registrar.seen[0]), 0.3)  # first the heads' probability (the query head's, here)
    if calls == 2:  # then the prior's, on every sample
        field = facet_field(fs, sample, prior, lambda i, points: np.full(len(points), 0.3))
        for i, surf in enumerate(registrar.surfaces):
            np.testing.assert_allclose(registrar.seen[1][i], field(i, surf.points), atol=1e-12)
        assert np.concatenate(registrar.seen[1]).std() > 0.1
