"""The flow checks the registrar's assembly (``eval.flow_check``): how far the denoiser moves each
fragment of the assembly scales that fragment's confidence."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import tiny_model
from torch import nn

from sare.geometry.kabsch import kabsch_segments
from sare.inference import FLOW_FLOOR, FLOW_SCALE, Pipeline, flow_factor, infer
from sare.interfaces import BackboneOutput, Registration


class _Oracle(nn.Module):
    """A backbone that always predicts the true assembly (``batch.coord_gt``), as an x0 or a
    velocity network, so the flow's check can be computed by hand."""

    def __init__(self, prediction: str) -> None:
        super().__init__()
        self.prediction = prediction

    def forward(self, x, t, cond, batch, layers=()):
        target = batch.coord_gt
        if self.prediction == "x0":
            return BackboneOutput(target)
        tq = t[batch.query_obj()][:, None]
        return BackboneOutput((x - target) / tq.clamp_min(1e-6))  # v with x_t - t v = x0


def _oracle_model(registry, prediction: str):
    model = tiny_model(registry, [])
    model.prediction = prediction
    model.backbone = _Oracle(prediction)
    return model


@pytest.mark.parametrize("prediction", ["x0", "velocity"])
def test_assembly_error_is_the_squared_pull_of_each_query(registry, batch_and_samples, prediction):
    """A fragment moved by d from where the flow puts it has error |d|^2 on each of its queries;
    the rest of the assembly and the clamped anchor have none."""
    samples, batch = batch_and_samples
    model = _oracle_model(registry, prediction)
    coords = batch.coord_gt.clone()
    free = (~batch.hard).nonzero().flatten()
    moved = int(free[0])
    shift = torch.tensor([0.03, -0.04, 0.0])
    in_moved = batch.part == moved
    coords[in_moved] += shift
    noises = [torch.randn_like(coords) for _ in range(2)]
    error = model.assembly_error(batch, coords, noises, (0.1, 0.3))
    torch.testing.assert_close(error[in_moved], torch.full((int(in_moved.sum()),), float((shift**2).sum())), atol=1e-5, rtol=1e-4)
    assert float(error[~in_moved].abs().max()) < 1e-8


class _OneWrong:
    """Registers every object at its true poses but one free fragment, turned a quarter turn, all
    at the same registrar confidence (a subassembly shares one)."""

    def __init__(self, right: list[tuple[np.ndarray, np.ndarray]]) -> None:
        self.right = right

    def register(self, surfaces, frac_prob, contact_prob, anchor, fixed=(), seed=0, partner_prob=None):
        rot, trans = (a.copy() for a in self.right[seed])
        k = len(surfaces)
        wrong = next(i for i in range(k) if i != anchor)
        rot[wrong] = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]) @ rot[wrong]
        return Registration(rot, trans, np.ones(k, bool), np.full(k, 0.9), [], [list(range(k))])


def _true_poses(batch, samples):
    rot, trans = kabsch_segments(batch.coord_in, batch.coord_gt, batch.offset_part)
    out, start = [], 0
    for s in samples:
        k = len(s.counts)
        out.append((rot[start : start + k].double().numpy(), trans[start : start + k].double().numpy()))
        start += k
    return out


def test_the_flow_check_lowers_the_confidence_of_the_fragment_it_pulls_away(registry, batch_and_samples):
    """Each placed free fragment's confidence becomes the registrar's times
    exp(-max(0, error - FLOW_FLOOR) / FLOW_SCALE) of its own queries: the turned fragment loses
    confidence, the right ones keep theirs, and the poses are the registrar's either way."""
    samples, batch = batch_and_samples
    model = _oracle_model(registry, "x0")
    sampler = registry.build("sampler", {"name": "euler", "steps": 2}, key="test")
    right = _true_poses(batch, samples)
    indices = list(range(len(samples)))
    plain, _ = infer(model, batch, samples, Pipeline(sampler, registrar=_OneWrong(right), labels="none"), seed=0, indices=indices)
    checked, _ = infer(model, batch, samples, Pipeline(sampler, registrar=_OneWrong(right), labels="none", flow_check=True), seed=0, indices=indices)
    for s, a, b in zip(samples, plain, checked):
        wrong = next(i for i in range(len(s.counts)) if i != s.anchor)
        free = ~np.asarray(s.hard, bool)
        np.testing.assert_array_equal(a.rotations, b.rotations)
        assert a.flow_error is None and "flow_error" not in a.record() and "flow_error" in b.record()
        np.testing.assert_allclose(a.registration.confidence, 0.9)
        np.testing.assert_allclose(b.registration.confidence[free], 0.9 * flow_factor(b.flow_error[free]))
        np.testing.assert_allclose(b.registration.confidence[~free], 0.9)  # the anchor is not checked
        others = [i for i in range(len(s.counts)) if free[i] and i != wrong]
        assert b.flow_error[wrong] > 1e-3 and all(b.flow_error[i] < 1e-8 for i in others)
        assert all(b.registration.confidence[wrong] < b.registration.confidence[i] for i in others)


def test_the_flow_factor_spares_errors_below_the_floor():
    factor = flow_factor(np.array([0.0, FLOW_FLOOR, FLOW_FLOOR + FLOW_SCALE, FLOW_FLOOR + 3 * FLOW_SCALE]))
    np.testing.assert_allclose(factor, [1.0, 1.0, np.exp(-1.0), np.exp(-3.0)])
