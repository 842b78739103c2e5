"""Per-pair structure: partner labels (which neighbour each query touches) and registration of
per-pair patches, the route for K >= 3 where one fracture mask per fragment is ambiguous."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from sare.data.preprocess import LABEL_SEED, RPF_POINTS, evaluation_points, pose_object, sample_object
from sare.data.sample import collate
from sare.registrar_inputs import densify, fracture_of, input_frame_surfaces, oracle_partner
from tests.conftest import RecordingRegistrar, fractured, tiny_model


def _sample(registry, family: str, pieces: int, seed: int, shuffle: bool = True):
    fs = fractured(registry, family, pieces, seed, fracturer="voronoi")
    alloc = registry.build("allocator", {"name": "area", "min_per_part": 8}, key="test")
    obj = sample_object(fs, alloc, 128, np.random.default_rng(seed), dense_per_query=3)
    return fs, obj, pose_object(obj, np.random.default_rng([seed, 1]), rotate_parts=True, shuffle=shuffle)


def test_partner_labels_name_the_nearest_touching_fragment_in_sample_order(registry):
    fs, obj, sample = _sample(registry, "blob", 4, 2)
    assert (sample.partner >= 0).sum() > 0
    np.testing.assert_array_equal(sample.partner >= 0, sample.frac_label > 0)
    own = np.repeat(np.arange(len(sample.counts)), sample.counts)
    assert not np.any(sample.partner == own)
    # in the assembled frame the named partner is the closest other fragment's surface (its dense
    # samples and RPF-density samples, what the labels are measured against; the fixture's poses are identity)
    extra = evaluation_points(fs.fragments, obj.areas, RPF_POINTS, LABEL_SEED)
    trees = [cKDTree(np.concatenate([d, e])) for d, e in zip(obj.dense, extra)]
    for i, (dense, idx, partner) in enumerate(zip(obj.dense, obj.query_idx, obj.partner)):
        for q in np.flatnonzero(partner >= 0):
            dist = [tree.query(dense[idx[q]])[0] if j != i else np.inf for j, tree in enumerate(trees)]
            assert partner[q] == int(np.argmin(dist))
    # the sample (fragments shuffled) names the same partners, in its own order
    order = [obj.names.index(n) for n in sample.names]
    assert order != sorted(order)
    starts = np.cumsum([0, *sample.counts[:-1]])
    for s_idx, o_idx in enumerate(order):
        got = sample.partner[starts[s_idx] : starts[s_idx] + sample.counts[s_idx]]
        named = [sample.names[p] if p >= 0 else None for p in got]
        assert sorted(map(str, named)) == sorted(str(obj.names[p]) if p >= 0 else "None" for p in obj.partner[o_idx])
    batch = collate([sample])
    np.testing.assert_array_equal(batch.partner.numpy(), sample.partner)


def test_per_pair_patches_assemble_a_three_piece_object(registry):
    """Ground-truth partners (the samples of i touching j) register every pair of a 3-piece
    object: each free fragment to < 1° and < 1 % of the extent (chained over the contact graph, ``assembly: tree``; sharp labels: ``pair_patches: given``)."""
    fs, _, sample = _sample(registry, "blob", 3, 5, shuffle=False)
    rng = np.random.default_rng(3)
    surfaces = input_frame_surfaces(fs, sample, 2500, rng)
    partner = oracle_partner(sample, surfaces, 0.03)
    surfaces, probs = densify(fs, sample, surfaces, fracture_of(partner), 1500, rng)
    partners = [partner(i, s.points) for i, s in enumerate(surfaces)]
    assert all(p.shape == (len(s.points), 3) and p.max(1).max() == 1.0 for p, s in zip(partners, surfaces))
    reg = registry.build("registrar", {"name": "fracture_match", "assembly": "tree", "pair_patches": "given"}, key="test").register(
        surfaces, probs, sample.contact, sample.anchor, seed=0, partner_prob=partners)
    extent = float(np.ptp(np.concatenate([s.points for s in surfaces]), axis=0).max())
    assert reg.placed.all()
    for i in range(3):
        gt = sample.gt_rel[i]
        angle = np.degrees(Rotation.from_matrix(reg.rotations[i] @ gt[:3, :3].T).magnitude())
        assert angle < 1.0, f"fragment {i}: {angle:.2f} degrees"
        assert np.linalg.norm(reg.translations[i] - gt[:3, 3]) < 1e-2 * extent


@pytest.mark.parametrize("labels", ["oracle", "oracle_fracture", "none", "predicted_fracture"])
def test_label_modes_are_accepted(labels):
    from sare.inference import LABELS, Pipeline

    assert labels in LABELS
    assert Pipeline(sampler=None, labels=labels).labels == labels  # type: ignore[arg-type]


def test_structure_read_on_the_noise_ignores_the_sampled_assembly(registry, batch_and_samples):
    """``structure_time=1`` reads the heads on the pass's noise (shape only): two samplers that
    end in different assemblies give the same structure; at 0 (on the assembly) they differ."""
    import torch


    _, batch = batch_and_samples
    model = tiny_model(registry, ["fracture", "contact", "partner"])
    noise = torch.randn(batch.num_queries, 3, generator=torch.Generator().manual_seed(1))
    short, long = (registry.build("sampler", {"name": "euler", "steps": n}, key="test") for n in (1, 4))
    for time, same in ((1.0, True), (0.0, False)):
        a, b = (model.predict(batch, s, noise, structure_time=time) for s in (short, long))
        assert not torch.allclose(a.coords, b.coords)
        for key in ("fracture", "contact", "partner"):
            assert torch.allclose(a.structure[key], b.structure[key]) == same, (time, key)


def test_predicted_partners_reach_the_registrar_per_sample(registry, batch_and_samples):
    """With a partner head, the inference path hands the registrar (n_i, K) partner probabilities
    for every dense sample, each row the nearest query's distribution over the other fragments."""

    from sare.inference import Pipeline, infer

    recording = RecordingRegistrar()
    seen = recording.seen

    samples, batch = batch_and_samples
    model = tiny_model(registry, ["contact", "partner"])
    sampler = registry.build("sampler", {"name": "euler", "steps": 2}, key="test")
    infer(model, batch, samples, Pipeline(sampler, registrar=recording, structure_time=1.0), seed=0, indices=list(range(len(samples))))
    assert len(seen) == len(samples)
    for (surfaces, frac_prob, partner_prob), sample in zip(seen, samples):
        k = len(sample.counts)
        assert partner_prob is not None and len(partner_prob) == k
        for i, (surf, frac, partner) in enumerate(zip(surfaces, frac_prob, partner_prob)):
            assert partner.shape == (len(surf.points), k)
            assert np.all(partner[:, i] < 1e-6) and np.all(partner.sum(1) <= 1 + 1e-5)
            np.testing.assert_allclose(frac, partner.sum(1), atol=1e-6)  # fracture = "not none"
