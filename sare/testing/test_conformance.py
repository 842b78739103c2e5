"""Registry-driven conformance tests: every registered component of every kind (plugins
included) is checked against its interface. A new component is tested without new test code.

Run them from an installed sare against whatever plugins the environment holds (a plugin's own CI)::

    pip install "sare-reassembly[test]" ./my-plugin
    python -m pytest -q --pyargs sare.testing -k my_component

Each test builds the component from ``{name: NAME, **TEST_CONFIG}``: a component may declare a
small ``TEST_CONFIG`` dict of constructor arguments (to keep it fast); without one it is built
from its constructor's defaults alone (``{name: NAME}``), plus the arguments the stage supplies at
run time (e.g. a head's ``width``). A component needing an optional package names it in
``REQUIRES`` (its tests skip without it). Encoders get batches made by :mod:`sare.testing.fixtures`:
three small fractured objects posed as training poses them (see :class:`sare.interfaces.Encoder`).
"""

from __future__ import annotations

import pickle
from dataclasses import replace

import numpy as np
import pytest
import torch

from sare.batch import QueryBatch
from sare.interfaces import INTERFACES, Guide
from sare.plugins import load_plugins

REGISTRY = load_plugins().registry  # names only, for parametrising; each build uses a fresh plugin set


def names(kind: str) -> list[str]:
    return REGISTRY.names(kind)


def build(kind: str, name: str, **runtime):
    registry = load_plugins().registry
    factory = registry.get(kind, name).load()
    pytest.importorskip(getattr(factory, "REQUIRES", "sare"))  # an optional package the component needs
    node = {"name": name, **getattr(factory, "TEST_CONFIG", {})}
    return registry.build(kind, node, key=f"test.{kind}", **runtime)


def test_every_kind_has_a_builtin():
    for kind in INTERFACES:
        assert names(kind), f"no {kind} registered"


def _other_objects_changed(batch: QueryBatch) -> QueryBatch:
    """Same batch with every object but the first moved and rotated (inputs only)."""
    moved = batch.query_obj() > 0
    dense_moved = batch.part_obj[batch.dense_part()] > 0
    rot = torch.tensor([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    return replace(
        batch,
        coord_in=torch.where(moved[:, None], batch.coord_in @ rot.T + 0.3, batch.coord_in),
        normal_in=torch.where(moved[:, None], batch.normal_in @ rot.T, batch.normal_in),
        dense_coord=torch.where(dense_moved[:, None], batch.dense_coord @ rot.T + 0.3, batch.dense_coord),
        dense_normal=torch.where(dense_moved[:, None], batch.dense_normal @ rot.T, batch.dense_normal),
    )


@pytest.mark.parametrize("name", names("encoder"))
def test_encoder_contract(name, batch):
    enc = build("encoder", name).eval()
    z = enc(batch)
    assert z.shape == (batch.num_queries, enc.latent_dim) and z.dtype == torch.float32
    assert torch.isfinite(z).all()
    assert torch.equal(z, enc(batch)), "eval-mode encoding must be deterministic"
    first = batch.query_obj() == 0
    z2 = enc(_other_objects_changed(batch))
    assert torch.allclose(z[first], z2[first], atol=1e-5), "a latent may depend only on its own fragment"
    if not enc.frozen:
        enc.train()
        enc(batch).square().mean().backward()
        assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in enc.parameters())


@pytest.mark.parametrize("name", names("backbone"))
def test_backbone_contract(name, batch):
    net = build("backbone", name).eval()
    cond = torch.randn(batch.num_queries, net.width)
    x = torch.randn(batch.num_queries, 3)
    t = torch.full((batch.num_objects,), 0.5)
    out = net(x, t, cond, batch, layers=(1, net.num_layers))
    assert out.velocity.shape == (batch.num_queries, 3)
    assert set(out.hidden) == {1, net.num_layers} and out.hidden[1].shape == (batch.num_queries, net.width)
    assert torch.equal(out.velocity, net(x, t, cond, batch).velocity)
    # objects do not see each other
    first = batch.query_obj() == 0
    x2 = torch.where(first[:, None], x, x + 1.0)
    assert torch.allclose(out.velocity[first], net(x2, t, cond, batch).velocity[first], atol=1e-5)


@pytest.mark.parametrize("name", names("head"))
def test_head_contract(name, batch):
    head = build("head", name, width=16)
    h = torch.randn(batch.num_queries, 16, requires_grad=True)
    logits = head(h, batch)
    kmax = batch.contact.shape[-1]
    expected = {"fracture": (batch.num_queries,), "contact": tuple(batch.contact.shape), "partner": (batch.num_queries, kmax + 1)}[head.target]
    assert logits.shape == expected
    if head.target == "contact":
        assert torch.allclose(logits, logits.transpose(1, 2)), "contact logits must be symmetric"
    if head.target == "partner":  # a distribution over the other fragments of the object and "none"
        probs = head.probabilities(logits)
        assert torch.allclose(probs.sum(-1), torch.ones(batch.num_queries), atol=1e-5)
        own = batch.part_local[batch.part]
        assert probs.gather(1, own[:, None]).max() < 1e-6, "a query cannot touch its own fragment"
        beyond = torch.arange(kmax)[None] >= batch.num_parts[batch.query_obj()][:, None]
        assert probs[:, :kmax][beyond].sum() < 1e-5, "padding columns must get no mass"
    loss = head.loss(logits, batch)
    assert loss.ndim == 0 and torch.isfinite(loss)
    loss.backward()
    assert h.grad is not None and h.grad.abs().sum() > 0
    probs = head.probabilities(logits)
    assert ((probs >= 0) & (probs <= 1)).all()


@pytest.mark.parametrize("name", names("sampler"))
def test_sampler_contract(name, batch):
    sampler = build("sampler", name)
    x1 = torch.randn(batch.num_queries, 3, generator=torch.Generator().manual_seed(1))
    velocity = torch.tensor([0.1, -0.2, 0.3])
    seen_t = []

    def field(x, t):
        seen_t.append(float(t[0]))
        return velocity.expand_as(x)

    x0 = sampler.sample(field, x1, batch)
    hard = batch.query_mask(batch.hard)
    assert torch.equal(x0[hard], batch.coord_in[hard]), "hard-clamped fragments must stay exactly in place"
    assert seen_t[0] == 1.0 and all(a > b for a, b in zip(seen_t, seen_t[1:]))
    if not sampler.rigid_projection:  # a constant field transports x1 to x1 - v exactly
        assert torch.allclose(x0[~hard], x1[~hard] - velocity, atol=1e-5)
    assert torch.equal(x0, sampler.sample(field, x1, batch)), "sampling must be deterministic"
    # guidance with alpha = 1 and a perfect reference returns the reference (samplers that use it)
    ref = batch.coord_gt
    guided = sampler.sample(field, x1, batch, Guide(mask=~hard, reference=ref, alpha=1.0))
    if name == "refine":
        assert torch.allclose(guided, torch.where(hard[:, None], batch.coord_in, ref), atol=1e-6)


@pytest.mark.parametrize("name", names("verifier"))
def test_verifier_contract(name, batch):
    ver = build("verifier", name)
    reports = ver.verify(batch.coord_gt, batch.frac_label, batch.contact, batch)
    assert len(reports) == batch.num_objects
    for rep, k in zip(reports, batch.num_parts.tolist()):
        assert all(0 <= i < k for i in rep.stable)
        assert all(0 <= e.first < k and 0 <= e.second < k and e.reason for e in rep.edges)


@pytest.mark.parametrize("name", names("allocator"))
@pytest.mark.parametrize("k", [1, 2, 7, 50])
@pytest.mark.parametrize("budget", [100, 1024, 5120])
def test_allocator_contract(name, k, budget):
    areas = np.random.default_rng(k).uniform(0.01, 3.0, k)
    counts = build("allocator", name).allocate(areas.tolist(), budget)
    assert len(counts) == k and sum(counts) == budget and min(counts) >= 0


@pytest.mark.parametrize("name", names("fracturer"))
def test_fracturer_contract(name):
    import trimesh

    mesh = trimesh.creation.icosphere(subdivisions=2, radius=0.5)
    pieces = build("fracturer", name).fracture(mesh, 3, seed=0)
    assert len(pieces) == 3 and all(p.is_watertight for p in pieces)
    assert np.isclose(sum(p.volume for p in pieces), mesh.volume, rtol=1e-6)
    again = build("fracturer", name).fracture(mesh, 3, seed=0)
    assert all(np.array_equal(a.vertices, b.vertices) for a, b in zip(pieces, again)), "must be deterministic under a seed"


@pytest.mark.parametrize("name", names("reader"))
def test_reader_implements_interface(name):
    """Readers need a dataset on disk in their own layout; their behaviour is in test_readers.py."""
    from sare.interfaces import Reader

    assert issubclass(REGISTRY.get("reader", name).load(), Reader)


@pytest.mark.parametrize("name", names("logger"))
def test_logger_contract(name, tmp_path):
    """A logger writes inside the training directory only, and reopening it at an earlier step
    (a resume) continues the same record."""
    run = tmp_path / "train"
    for start, steps in ((0, (1, 2, 3)), (2, (3, 4))):
        logger = build("logger", name)
        logger.open(run, start, {"train": {"lr": 1e-3}})
        for step in steps:
            logger.log(step, {"loss": 1.0 / step, "lr": 1e-3})
        logger.log(steps[-1], {"PA": 0.5}, split="val")
        logger.close()
    assert [p.name for p in tmp_path.iterdir()] == ["train"] and any(run.iterdir())


@pytest.mark.parametrize("name", names("registrar"))
def test_registrar_contract(name, batch_and_samples):
    """Shapes, the anchor kept at its input pose (with the flow's poses as seeds too), proper
    rotations, confidences in [0, 1], edge indices in range, and the same result for the same seed."""
    from sare.inference import model_surfaces

    samples, _ = batch_and_samples
    sample = samples[0]
    surfaces = model_surfaces(sample)
    k = len(surfaces)
    rng = np.random.default_rng(0)
    probs = [rng.random(len(s.points)) for s in surfaces]
    contact = np.full((k, k), 0.9)
    registrar = build("registrar", name)
    reg = registrar.register(surfaces, probs, contact, sample.anchor, seed=3)
    assert reg.rotations.shape == (k, 3, 3) and reg.translations.shape == (k, 3)
    assert reg.placed.shape == (k,) and reg.placed.dtype == bool and reg.placed[sample.anchor]
    np.testing.assert_allclose(reg.rotations[sample.anchor], np.eye(3), atol=1e-9)
    np.testing.assert_allclose(reg.translations[sample.anchor], 0.0, atol=1e-9)
    np.testing.assert_allclose(reg.rotations @ reg.rotations.transpose(0, 2, 1), np.tile(np.eye(3), (k, 1, 1)), atol=1e-6)
    assert np.all(np.linalg.det(reg.rotations) > 0)
    assert np.all((reg.confidence >= 0) & (reg.confidence <= 1))
    assert all(0 <= e.first < k and 0 <= e.second < k and e.first != e.second for e in reg.edges)
    assert sorted(f for group in reg.subassemblies for f in group) == sorted(np.flatnonzero(reg.placed).tolist())
    again = registrar.register(surfaces, probs, contact, sample.anchor, seed=3)
    np.testing.assert_array_equal(again.rotations, reg.rotations)
    np.testing.assert_array_equal(again.translations, reg.translations)
    copied = pickle.loads(pickle.dumps(registrar))  # what eval.workers sends to its processes
    np.testing.assert_array_equal(copied.register(surfaces, probs, contact, sample.anchor, seed=3).rotations, reg.rotations)
    # the flow's poses as starting hypotheses (eval.flow_seeds): the anchor still stays put
    seeded = registrar.register(surfaces, probs, contact, sample.anchor, seed=3, initial=np.tile(np.eye(4), (2, k, 1, 1)))
    assert seeded.rotations.shape == (k, 3, 3) and seeded.placed[sample.anchor]
    np.testing.assert_allclose(seeded.rotations[sample.anchor], np.eye(3), atol=1e-9)
    np.testing.assert_allclose(seeded.translations[sample.anchor], 0.0, atol=1e-9)


@pytest.mark.parametrize("name", names("surface_head"))
def test_surface_head_contract(name, batch_and_samples):
    """Unfitted until fit; the fit leaves the global random stream alone and the head frozen;
    probabilities in [0, 1], one per sample, unchanged by a rigid motion of the fragment; the fit
    survives a state-dict round trip and pickling (what eval.workers sends)."""
    from scipy.spatial.transform import Rotation

    from sare.inference import model_surfaces
    from sare.interfaces import SurfacePoints

    surfaces = model_surfaces(batch_and_samples[0][0])
    labels = [np.linalg.norm(s.points - s.points.mean(0), axis=1) > np.median(np.linalg.norm(s.points - s.points.mean(0), axis=1)) for s in surfaces]
    head = build("surface_head", name)
    assert not head.fitted and head.points >= 1
    rng_state = torch.random.get_rng_state()
    head.fit(surfaces, labels, seed=0)
    assert head.fitted
    assert torch.equal(torch.random.get_rng_state(), rng_state)  # the flow's random stream is untouched
    assert all(not p.requires_grad and p.grad is None for p in head.parameters())  # frozen, nothing for the flow's clipping
    prob = head.probability(surfaces[0])
    assert prob.shape == (len(surfaces[0].points),) and np.all((prob >= 0) & (prob <= 1))
    rot = Rotation.random(random_state=2).as_matrix()
    moved = SurfacePoints(surfaces[0].points @ rot.T + 0.4, surfaces[0].normals @ rot.T)
    np.testing.assert_allclose(head.probability(moved), prob, atol=1e-3)
    fresh = build("surface_head", name)
    fresh.load_state_dict(head.state_dict())
    np.testing.assert_array_equal(fresh.probability(surfaces[0]), prob)
    np.testing.assert_array_equal(pickle.loads(pickle.dumps(head)).probability(surfaces[0]), prob)
