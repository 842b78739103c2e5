"""The flow's poses seed the registrar (``eval.flow_seeds``): a pose only the flow finds is kept on
the registrar's own evidence, a wrong flow pose loses to the search, and every draw reaches the
registrar from the inference path."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation
from test_registrar import ASSEMBLIES, _errors, _instance

from sare.errors import SareError
from sare.interfaces import Registration

#: a search that tries one coarse rotation per patch pair: it misses a randomly turned fragment
BLIND = {"twists": 0, "random_rotations": 0, "region_rotations": 0, "regroup": 0}


def _flow_poses(sample, free: int, turn_deg: float, shift: float) -> np.ndarray:
    """(1, K, 4, 4): the anchor at identity, ``free`` at its true pose turned by ``turn_deg`` and shifted."""
    poses = np.tile(np.eye(4), (1, len(sample.counts), 1, 1))
    true = sample.gt_rel[free]
    axis = np.array([0.6, 0.8, 0.0])
    poses[0, free, :3, :3] = Rotation.from_rotvec(np.radians(turn_deg) * axis).as_matrix() @ true[:3, :3]
    poses[0, free, :3, 3] = true[:3, 3] + shift
    return poses


@pytest.mark.parametrize("assembly", ASSEMBLIES)
@pytest.mark.parametrize("family,seed", [("blob", 0), ("box", 2)])
def test_a_pose_only_the_flow_finds_is_registered(registry, family, seed, assembly):
    _, sample, surfaces, probs = _instance(registry, family, 2, seed)
    free = 1 - sample.anchor
    registrar = registry.build("registrar", {"name": "fracture_match", "assembly": assembly, **BLIND}, key="test")
    alone = registrar.register(surfaces, probs, np.ones((2, 2)), sample.anchor)
    assert not alone.placed[free] or _errors(sample, alone, free)[0] > 20.0  # the blind search misses it
    assert alone.from_flow is None and "from_flow" not in alone.to_dict()

    seeded = registrar.register(surfaces, probs, np.ones((2, 2)), sample.anchor, initial=_flow_poses(sample, free, 12.0, 0.02))
    angle, _ = _errors(sample, seeded, free)
    assert seeded.placed[free] and angle < 1.0  # the flow's rough pose, refined on the fracture surfaces
    assert seeded.from_flow == (free,) and seeded.to_dict()["from_flow"] == [free]
    assert [e.seeded for e in seeded.edges if e.kept] == [True]


def test_a_wrong_flow_pose_loses_to_the_search(registry):
    _, sample, surfaces, probs = _instance(registry, "blob", 2, 0)
    free = 1 - sample.anchor
    registrar = registry.build("registrar", {"name": "fracture_match"}, key="test")
    reg = registrar.register(surfaces, probs, np.ones((2, 2)), sample.anchor, initial=_flow_poses(sample, free, 150.0, 0.3))
    assert reg.placed[free] and _errors(sample, reg, free)[0] < 1.0
    assert reg.from_flow == ()


class SeedRecorder:
    """Records the flow poses the inference path hands it; places only the anchor."""

    def __init__(self) -> None:
        self.initial: list[np.ndarray | None] = []

    def register(self, surfaces, frac_prob, contact_prob, anchor, fixed=(), seed=0, partner_prob=None, initial=None):
        self.initial.append(initial)
        k = len(surfaces)
        placed = np.arange(k) == anchor
        return Registration(np.tile(np.eye(3), (k, 1, 1)), np.zeros((k, 3)), placed, placed.astype(float), [], [[anchor]])


def test_every_draw_of_the_flow_reaches_the_registrar(registry, batch_and_samples):
    from conftest import tiny_model

    from sare.inference import Pipeline, infer, object_noise

    samples, batch = batch_and_samples
    model = tiny_model(registry, ["fracture", "contact"])
    sampler = registry.build("sampler", {"name": "euler", "steps": 2}, key="test")
    indices = list(range(len(samples)))
    off, on = SeedRecorder(), SeedRecorder()
    infer(model, batch, samples, Pipeline(sampler, samples=2, registrar=off), seed=3, indices=indices)
    infer(model, batch, samples, Pipeline(sampler, samples=2, registrar=on, flow_seeds=True), seed=3, indices=indices)
    assert off.initial == [None] * len(samples)
    with torch.no_grad():
        draws = [model.predict(batch, sampler, object_noise(samples, indices, 3, d, batch.device)) for d in range(2)]
    start = 0
    for sample, initial in zip(samples, on.initial):
        k = len(sample.counts)
        assert initial is not None and initial.shape == (2, k, 4, 4)
        for d, pred in enumerate(draws):
            np.testing.assert_allclose(initial[d, :, :3, :3], pred.rotations[start : start + k].double().numpy(), atol=1e-5)
            np.testing.assert_allclose(initial[d, :, :3, 3], pred.translations[start : start + k].double().numpy(), atol=1e-5)
        start += k


def test_a_registrar_without_initial_poses_is_refused_with_the_fix(registry):
    from conftest import RecordingRegistrar

    from sare.inference import Pipeline

    sampler = registry.build("sampler", {"name": "euler", "steps": 2}, key="test")
    with pytest.raises(SareError, match=r"^eval.flow_seeds: the registrar RecordingRegistrar takes no initial poses .*set eval.flow_seeds=false$"):
        Pipeline(sampler, registrar=RecordingRegistrar(), flow_seeds=True)
