"""SARe-Refine after a registrar: the verifier, not the registrar, decides what is kept and which of
two poses a resampled fragment ends with."""

from __future__ import annotations

import numpy as np
import torch
from conftest import tiny_model

from sare.assemble import fragment_confidence
from sare.geometry.kabsch import apply_segments
from sare.inference import Pipeline, Refiner, infer
from sare.interfaces import EdgeDecision, ObjectVerification, Registration

OBJECT = 2  # the fixture's blob, K = 4


def _turn(k: int) -> tuple[np.ndarray, np.ndarray]:
    """Distinct registrar poses per fragment: turned about z by 10° per index, shifted along x."""
    angles = np.radians(10.0 * np.arange(k))
    rot = np.zeros((k, 3, 3))
    rot[:, 0, 0] = rot[:, 1, 1] = np.cos(angles)
    rot[:, 0, 1], rot[:, 1, 0] = -np.sin(angles), np.sin(angles)
    rot[:, 2, 2] = 1.0
    return rot, np.stack([0.01 * np.arange(k), np.zeros(k), np.zeros(k)], 1)


class PlacesAll:
    """Places every fragment at :func:`_turn`'s poses."""

    def register(self, surfaces, frac_prob, contact_prob, anchor, fixed=(), seed=0, partner_prob=None):
        k = len(surfaces)
        rot, trans = _turn(k)
        return Registration(rot, trans, np.ones(k, bool), np.full(k, 0.7), [], [list(range(k))])


class Scripted:
    """A verifier whose decisions are given: on its first call it keeps the edge (anchor, first free)
    of OBJECT, on its second the edge (anchor, second free); it rejects every other edge. Records
    the coordinates it is given."""

    def __init__(self, anchor: int, free: list[int]):
        self.anchor, self.free, self.coords, self.fracture = anchor, free, [], []

    def verify(self, coords, frac_prob, contact_prob, batch):
        self.coords.append(coords.clone())
        self.fracture.append(frac_prob.clone())
        keep = (self.anchor, self.free[len(self.coords) - 1])
        out = []
        for b in range(batch.num_objects):
            k = int(batch.num_parts[b])
            edges = [EdgeDecision(i, j, 0.9, b == OBJECT and {i, j} == set(keep), "scripted") for i in range(k) for j in range(i + 1, k)]
            stable = sorted(keep) if b == OBJECT and len(self.coords) == 1 else []
            out.append(ObjectVerification(edges=edges, stable=stable))
        return out


class Recording(Refiner):
    def resample(self, model, batch, stable, reference, noise):
        self.known = stable.clone()
        self.second = super().resample(model, batch, stable, reference, noise)
        return self.second


def test_the_verifier_chooses_between_the_registrar_and_the_second_pass(registry, batch_and_samples):
    samples, batch = batch_and_samples
    sample = samples[OBJECT]
    anchor = sample.anchor
    free = [i for i in range(len(sample.counts)) if i != anchor]
    verifier = Scripted(anchor, free)
    refiner = Recording(verifier, registry.build("sampler", {"name": "refine", "steps": 2, "alpha": 0.5}, key="test"))
    sampler = registry.build("sampler", {"name": "euler", "steps": 2}, key="test")
    model = tiny_model(registry, ["fracture", "contact"])
    outcomes, _ = infer(model, batch, samples, Pipeline(sampler, refiner=refiner, registrar=PlacesAll()), seed=1, indices=list(range(len(samples))))

    # the first check is of the registered assembly itself
    rot = torch.from_numpy(np.concatenate([_turn(len(s.counts))[0] for s in samples])).float()
    trans = torch.from_numpy(np.concatenate([_turn(len(s.counts))[1] for s in samples])).float()
    torch.testing.assert_close(verifier.coords[0], apply_segments(rot, trans, batch.coord_in, batch.offset_part))
    # known in the second pass: every anchor, and the verified fragment of OBJECT
    start = sum(len(s.counts) for s in samples[:OBJECT])
    expected = np.concatenate([np.arange(len(s.counts)) == s.anchor for s in samples])
    expected[start + free[0]] = True
    np.testing.assert_array_equal(refiner.known.numpy(), expected)

    out = outcomes[OBJECT]
    rot, trans = _turn(len(sample.counts))
    second_rot = refiner.second.rotations[start : start + len(sample.counts)].double().numpy()
    for i in (anchor, free[0], free[2]):  # kept, and rejected in both checks: the registrar's pose
        np.testing.assert_allclose(out.rotations[i], rot[i])
        np.testing.assert_allclose(out.translations[i], trans[i])
    np.testing.assert_allclose(out.rotations[free[1]], second_rot[free[1]])  # joined to the anchor in the second check
    assert not np.allclose(out.rotations[free[1]], rot[free[1]], atol=1e-3)
    assert out.refined == (free[1],) and out.record()["refined"] == [free[1]]
    assert out.verification is not None and out.verification.stable == sorted([anchor, free[0]])
    assert all(o.refined == () for b, o in enumerate(outcomes) if b != OBJECT)  # every fragment placed, none joined
    conf = fragment_confidence(sample, out)
    assert conf[sample.names[free[1]]] == 0.0 and conf[sample.names[free[2]]] == 0.7 and conf[sample.names[anchor]] == 1.0


def test_an_unplaced_fragment_takes_the_second_pass_pose(registry, batch_and_samples):
    """What the registrar could not place is the flow's to fill in, verified or not."""
    samples, batch = batch_and_samples

    class AnchorOnly:
        def register(self, surfaces, frac_prob, contact_prob, anchor, fixed=(), seed=0, partner_prob=None):
            k = len(surfaces)
            placed = np.arange(k) == anchor
            return Registration(np.tile(np.eye(3), (k, 1, 1)), np.zeros((k, 3)), placed, placed.astype(float), [], [[anchor]])

    sample = samples[OBJECT]
    free = [i for i in range(len(sample.counts)) if i != sample.anchor]
    refiner = Recording(Scripted(sample.anchor, free), registry.build("sampler", {"name": "refine", "steps": 2, "alpha": 0.5}, key="test"))
    sampler = registry.build("sampler", {"name": "euler", "steps": 2}, key="test")
    outcomes, _ = infer(tiny_model(registry, ["fracture", "contact"]), batch, samples, Pipeline(sampler, refiner=refiner, registrar=AnchorOnly()),
                        seed=1, indices=list(range(len(samples))))
    for s, o in zip(samples, outcomes):
        assert o.refined == tuple(i for i in range(len(s.counts)) if i != s.anchor)


def test_the_verifier_reads_the_fracture_probability_the_registrar_read(registry, batch_and_samples):
    """Told the true fracture samples (``oracle_fracture``), the registrar reads them, not the query
    head; so does the verifier after it."""
    samples, batch = batch_and_samples
    sample = samples[OBJECT]
    free = [i for i in range(len(sample.counts)) if i != sample.anchor]
    verifier = Scripted(sample.anchor, free)
    refiner = Refiner(verifier, registry.build("sampler", {"name": "refine", "steps": 2, "alpha": 0.5}, key="test"))
    sampler = registry.build("sampler", {"name": "euler", "steps": 2}, key="test")
    pipeline = Pipeline(sampler, refiner=refiner, registrar=PlacesAll(), labels="oracle_fracture")
    outcomes, _ = infer(tiny_model(registry, ["fracture", "contact"]), batch, samples, pipeline, seed=1, indices=list(range(len(samples))))
    read = np.concatenate([o.registration.query_fracture for o in outcomes])
    head = np.concatenate([o.frac_prob for o in outcomes])
    assert read.shape == head.shape and not np.allclose(read, head, atol=0.05)
    for seen in verifier.fracture:  # both checks
        np.testing.assert_allclose(seen.numpy(), read, rtol=1e-6)
