"""The surface head: rotation-invariant descriptors, a fit that learns a fracture rim, its place in
training (fitted once before the flow, which it leaves bit-identical) and in inference (the
registrar's fracture probabilities on the dense samples)."""

from __future__ import annotations

import numpy as np
import torch
from conftest import RecordingRegistrar, fractured, tiny_model
from sare_heads.descriptors import describe, descriptor_dim
from scipy.spatial.transform import Rotation

from sare.interfaces import SurfacePoints
from sare.registrar_inputs import ORACLE_BAND, input_frame_surfaces, oracle_probability


def _labelled(registry, family: str, pieces: int, seed: int, count: int = 2000):
    """Dense samples of a fractured object's fragments with their ground-truth fracture labels."""
    from sare.data.preprocess import pose_object, sample_object

    fs = fractured(registry, family, pieces, seed, fracturer="voronoi")
    alloc = registry.build("allocator", {"name": "area", "min_per_part": 8}, key="test")
    sample = pose_object(sample_object(fs, alloc, 64, np.random.default_rng(seed)), np.random.default_rng(seed + 1))
    surfaces = input_frame_surfaces(fs, sample, count, np.random.default_rng(seed + 2))
    truth = oracle_probability(sample, surfaces, ORACLE_BAND)
    return fs, sample, surfaces, [truth(i, s.points) > 0.5 for i, s in enumerate(surfaces)]


def test_descriptors_do_not_change_under_a_rigid_motion():
    rng = np.random.default_rng(0)
    points = rng.normal(size=(600, 3)) * [1.0, 0.5, 0.05]
    normals = np.tile([0.0, 0.0, 1.0], (600, 1))
    rot = Rotation.random(random_state=1).as_matrix()
    here, there = describe(points, normals), describe(points @ rot.T + [0.3, -2.0, 5.0], normals @ rot.T)
    assert here.shape == (600, descriptor_dim())
    np.testing.assert_allclose(here, there, atol=2e-4)


def test_a_flat_patch_has_no_out_of_plane_spread_and_agreeing_normals():
    rng = np.random.default_rng(0)
    points = np.c_[rng.random((500, 2)), np.zeros(500)]
    d = describe(points, np.tile([0.0, 0.0, 1.0], (500, 1)))
    np.testing.assert_allclose(d[:, 0], 0.0, atol=1e-6)  # smallest eigenvalue share at the finest scale
    np.testing.assert_allclose(d[:, 2], 1.0, atol=1e-6)  # mean normal agreement


def test_fitted_head_finds_the_fracture_surfaces_of_a_held_out_object(registry):
    """Fitted on two broken vases, it marks a third (another seed) far above chance: AUROC > 0.9."""
    head = registry.build("surface_head", {"name": "descriptor_mlp", "steps": 400}, key="test")
    surfaces, labels = [], []
    for seed in (0, 1):
        _, _, s, y = _labelled(registry, "vase", 3, seed)
        surfaces += s
        labels += y
    fit = head.fit(surfaces, labels, seed=0)
    assert head.fitted and 0.0 < fit["positive_share"] < 1.0
    _, _, test_surfaces, test_labels = _labelled(registry, "vase", 3, 5)
    prob = np.concatenate([head.probability(s) for s in test_surfaces])
    truth = np.concatenate(test_labels)
    order = np.argsort(prob)
    ranks = np.empty(len(prob))
    ranks[order] = np.arange(1, len(prob) + 1)
    pos = truth.sum()
    auroc = (ranks[truth].sum() - pos * (pos + 1) / 2) / (pos * (len(truth) - pos))
    assert auroc > 0.9, auroc


def test_the_fit_travels_in_the_state_dict(registry):
    head = registry.build("surface_head", {"name": "descriptor_mlp", "steps": 20}, key="test")
    _, _, surfaces, labels = _labelled(registry, "box", 2, 0, count=500)
    head.fit(surfaces, labels, seed=0)
    fresh = registry.build("surface_head", {"name": "descriptor_mlp", "steps": 20}, key="test")
    assert not fresh.fitted
    fresh.load_state_dict(head.state_dict())
    assert fresh.fitted
    np.testing.assert_array_equal(fresh.probability(surfaces[0]), head.probability(surfaces[0]))
    assert not any(p.requires_grad for p in fresh.parameters())  # never trained by the flow's optimiser


def test_the_registrar_reads_the_surface_head_on_its_uniform_samples(registry, objects):
    """With a surface head, each registration sample's fracture probability is the head's value at
    the nearest uniform sample (so at the uniform samples themselves, exactly the head's output), and
    partner rows are rescaled to sum to it."""
    from sare.inference import Pipeline, infer

    recording = RecordingRegistrar()
    seen = recording.seen

    fs, sample, surfaces, labels = _labelled(registry, "vase", 3, 0)
    head = registry.build("surface_head", {"name": "descriptor_mlp", "steps": 50, "points": 400}, key="test")
    head.fit(surfaces, labels, seed=0)
    from sare.data.sample import collate

    model = tiny_model(registry, ["contact", "partner"])
    sampler = registry.build("sampler", {"name": "euler", "steps": 2}, key="test")
    pipeline = Pipeline(sampler, registrar=recording, structure_time=1.0, points=400, extra=100, surface_head=head)
    infer(model, collate([sample]), [sample], pipeline, seed=0, indices=[0], fragment_sets=[fs])
    (got, frac, partner), = seen
    for i, surf in enumerate(got):
        uniform = SurfacePoints(surf.points[:400], surf.normals[:400])
        np.testing.assert_allclose(frac[i][:400], head.probability(uniform), atol=1e-12)
        np.testing.assert_allclose(partner[i].sum(1), frac[i], atol=1e-9)
    assert Pipeline(sampler, registrar=recording, surface_head=head).points == 400  # the density it was fitted at


def test_fracture_fusion_hands_the_registrar_both_heads_opinions(registry):
    """eval.fracture_fusion = 0.5: each registration sample's fracture probability is the mean of
    the surface head's and the transformer's query head's (nearest query, partner rows summed); the
    query head's output reaches the registrar only then."""
    from sare.data.sample import collate
    from sare.inference import Pipeline, infer
    from sare.registrar_inputs import fracture_of, nearest_query

    fs, sample, surfaces, labels = _labelled(registry, "vase", 3, 0)
    head = registry.build("surface_head", {"name": "descriptor_mlp", "steps": 50, "points": 400}, key="test")
    head.fit(surfaces, labels, seed=0)
    model = tiny_model(registry, ["contact", "partner"])
    sampler = registry.build("sampler", {"name": "euler", "steps": 2}, key="test")

    def handed(fusion: float) -> tuple[list[np.ndarray], list[np.ndarray]]:
        recording = RecordingRegistrar()
        pipeline = Pipeline(sampler, registrar=recording, structure_time=1.0, points=400, extra=100, surface_head=head, fracture_fusion=fusion)
        outcome = infer(model, collate([sample]), [sample], pipeline, seed=0, indices=[0], fragment_sets=[fs])[0][0]
        (got, frac, _), = recording.seen
        query = fracture_of(nearest_query(sample, outcome.partner_prob))
        return [query(i, s.points[:400]) for i, s in enumerate(got)], [f[:400] for f in frac]

    query, fused = handed(0.5)
    _, alone = handed(0.0)
    for i in range(len(fused)):
        np.testing.assert_allclose(fused[i], 0.5 * alone[i] + 0.5 * query[i], atol=1e-9)
    assert max(np.abs(f - a).max() for f, a in zip(fused, alone)) > 0.01  # the query head moved the registrar's input
    with torch.no_grad():  # another query head: the fused input follows it, the surface head's alone does not
        for p in model.parameters():
            p.add_(0.05 * torch.randn_like(p))
    query2, fused2 = handed(0.5)
    _, alone2 = handed(0.0)
    assert max(np.abs(a - b).max() for a, b in zip(query, query2)) > 0.01
    for i in range(len(fused)):
        np.testing.assert_allclose(alone2[i], alone[i], atol=1e-12)
        np.testing.assert_allclose(fused2[i], 0.5 * alone[i] + 0.5 * query2[i], atol=1e-9)


def test_training_fits_the_surface_head_once_and_leaves_the_flow_unchanged(tmp_path):
    """A recipe with a surface head trains the same flow weights as one without (the head is
    fitted on its own, before the first step), and its checkpoint carries the fitted head."""
    from pathlib import Path

    from safetensors.torch import load_file

    from sare import stages
    from sare.config import load_recipe
    from sare.plugins import load_plugins

    root = Path(__file__).resolve().parents[1]
    tiny = ["model.encoder={name: shapevae, width: 32, heads: 2, num_layers: 1, embed_dim: 16, num_freqs: 4, frozen: false, checkpoint: null}",
            "model.backbone={name: dit, width: 32, num_layers: 2, heads: 2, ff_mult: 2, time_dim: 32, fourier_freqs: 4}",
            "model.head_layer=1", "data.queries=48", "data.allocator={name: area, min_per_part: 8}",
            "data.generate={objects: 3, pieces: 2-3, fractures: 1, seed: 0, subset: everyday, fracturer: {name: planar}}",
            "train.max_steps=3", "train.batch_size=2", "train.checkpoint_every=3", "run.threads=1", f"data.root={tmp_path / 'ds'}"]
    plugins = load_plugins()
    plain = load_recipe(root / "recipes" / "quickstart.yaml", [*tiny, "model.surface_head=null"])
    stages.data_stage(plain, plugins.registry)
    with_head = load_recipe(root / "recipes" / "quickstart.yaml", [*tiny, "model.surface_head={name: descriptor_mlp, steps: 30, points: 300}"])
    assert stages.train_key(with_head, plugins.registry) != stages.train_key(plain, plugins.registry)
    a = load_file(str(stages.train_stage(plain, tmp_path / "a", plugins, progress=False)))
    b = load_file(str(stages.train_stage(with_head, tmp_path / "b", plugins, progress=False)))
    assert bool(b["surface_head.fitted_flag"])
    assert {k for k in b if not k.startswith("surface_head.")} == set(a)
    for key, value in a.items():
        torch.testing.assert_close(b[key], value, rtol=0, atol=0)


def test_pooled_query_sums_the_rows_of_the_nearest_queries(batch_and_samples):
    """Each point gets the sum of the rows of its fragment's k nearest queries (hand-computed)."""
    from sare.registrar_inputs import pooled_query, split_queries

    sample = batch_and_samples[0][0]
    rows = np.random.default_rng(0).random((int(sample.counts.sum()), len(sample.counts)))
    points = sample.coord_in[:3].astype(np.float64) + 0.01
    got = pooled_query(sample, rows, 2)(0, points)
    coords, values = split_queries(sample, sample.coord_in)[0], split_queries(sample, rows)[0]
    for p, row in zip(points, got):
        nearest = np.argsort(np.linalg.norm(coords - p, axis=1))[:2]
        np.testing.assert_allclose(row, values[nearest].sum(0))


def test_point_clouds_without_normals_get_estimated_outward_normals():
    """A point-cloud fragment whose file has no normals (RPF HDF5 allows it) still gets the
    registrar's samples, with outward normals as preprocessing estimates them."""
    from sare.fragments import Fragment
    from sare.registrar_inputs import own_frame_samples

    rng = np.random.default_rng(0)
    sphere = rng.normal(size=(3000, 3))
    sphere /= np.linalg.norm(sphere, axis=1, keepdims=True)
    points, normals = own_frame_samples(Fragment("cloud", sphere, None), 500, np.random.default_rng(1))
    assert points.shape == normals.shape == (500, 3)
    assert np.all(np.einsum("ij,ij->i", normals, points) > 0.9)  # outward, along the radius
