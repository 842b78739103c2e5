"""The ``fracture_match`` registrar: known relative poses recovered from mating fracture surfaces,
planar ambiguity flagged, determinism, and unplaced fragments left to the generative pass."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sare.data.preprocess import pose_object, sample_object
from sare.errors import ConfigError
from sare.inference import Pipeline, infer
from sare.interfaces import SurfacePoints
from sare.plugins import load_plugins
from sare.registrar_inputs import densify, input_frame_surfaces, oracle_probability
from tests.conftest import fractured, tiny_model


def _instance(registry, family: str, pieces: int, seed: int, fracturer: str = "voronoi"):
    """A fractured object posed as the task poses it (free fragments randomly rotated), with
    registration samples and their ground-truth fracture probabilities."""
    fs = fractured(registry, family, pieces, seed, fracturer=fracturer)
    alloc = registry.build("allocator", {"name": "area", "min_per_part": 8}, key="test")
    obj = sample_object(fs, alloc, 96, np.random.default_rng(seed), dense_per_query=3)
    sample = pose_object(obj, np.random.default_rng([seed, 1]), rotate_parts=True)
    rng = np.random.default_rng([seed, 2])
    surfaces = input_frame_surfaces(fs, sample, 2500, rng)
    surfaces, probs = densify(fs, sample, surfaces, oracle_probability(sample, surfaces, 0.03), 1500, rng)
    return fs, sample, surfaces, probs


def _errors(sample, reg, i: int) -> tuple[float, float]:
    """(rotation error in degrees, translation error) of fragment i against ground truth."""
    gt = sample.gt_rel[i]
    angle = np.degrees(Rotation.from_matrix(reg.rotations[i] @ gt[:3, :3].T).magnitude())
    return float(angle), float(np.linalg.norm(reg.translations[i] - gt[:3, 3]))


#: every registered assembly (kind ``assembly``) meets the same registration tests
ASSEMBLIES = load_plugins().registry.names("assembly")


@pytest.mark.parametrize("assembly", ASSEMBLIES)
@pytest.mark.parametrize("family,seed", [("blob", 0), ("blob", 3), ("box", 2)])
def test_two_mating_fragments_recover_a_random_relative_pose(registry, family, seed, assembly):
    _, sample, surfaces, probs = _instance(registry, family, 2, seed)
    registrar = registry.build("registrar", {"name": "fracture_match", "assembly": assembly}, key="test")
    reg = registrar.register(surfaces, probs, np.ones((2, 2)), sample.anchor, seed=0)
    free = 1 - sample.anchor
    extent = float(np.ptp(np.concatenate([s.points for s in surfaces]), axis=0).max())
    angle, shift = _errors(sample, reg, free)
    assert reg.placed.all()
    assert angle < 1.0
    assert shift < 1e-3 * extent
    assert reg.confidence[free] > 0.5


@pytest.mark.parametrize("assembly", [
    "tree",
    pytest.param("greedy", marks=pytest.mark.xfail(strict=True, reason=(
        "known miss: the box's crease-merged fracture region (walls included) puts the centroid-aligned coarse "
        "poses 0.4 off; the greedy search settles on a 78-degree pose that mates 87 % of it, with confidence 0.87"))),
])
def test_planar_cut_is_resolved_or_flagged(registry, assembly):
    """Planar fracture faces fit under many poses: either interpenetration and coverage pick the
    right one, or the pose is reported with low confidence."""
    _, sample, surfaces, probs = _instance(registry, "box", 2, 0, fracturer="planar")
    registrar = registry.build("registrar", {"name": "fracture_match", "assembly": assembly}, key="test")
    reg = registrar.register(surfaces, probs, np.ones((2, 2)), sample.anchor)
    free = 1 - sample.anchor
    angle, _ = _errors(sample, reg, free)
    assert angle < 2.0 or reg.confidence[free] < 0.5


@pytest.mark.parametrize("assembly", ASSEMBLIES)
def test_registration_is_deterministic_under_a_seed(registry, assembly):
    _, sample, surfaces, probs = _instance(registry, "blob", 3, 5)
    registrar = registry.build("registrar", {"name": "fracture_match", "random_rotations": 32, "assembly": assembly}, key="test")
    a = registrar.register(surfaces, probs, np.ones((3, 3)), sample.anchor, seed=7)
    b = registrar.register(surfaces, probs, np.ones((3, 3)), sample.anchor, seed=7)
    np.testing.assert_array_equal(a.rotations, b.rotations)
    np.testing.assert_array_equal(a.translations, b.translations)
    assert a.to_dict() == b.to_dict()


@pytest.mark.parametrize("assembly", ASSEMBLIES)
def test_fragment_without_predicted_contact_is_left_unplaced(registry, assembly):
    _, sample, surfaces, probs = _instance(registry, "blob", 3, 5)
    lonely = next(i for i in range(3) if i != sample.anchor)
    contact = np.ones((3, 3))
    contact[lonely, :] = contact[:, lonely] = 0.0
    registrar = registry.build("registrar", {"name": "fracture_match", "assembly": assembly}, key="test")
    reg = registrar.register(surfaces, probs, contact, sample.anchor)
    assert not reg.placed[lonely]
    assert reg.placed[sample.anchor]
    lonely_edges = [e for e in reg.edges if lonely in (e.first, e.second)]
    assert lonely_edges and all(e.reason == "no predicted contact" for e in lonely_edges)


def test_an_unknown_assembly_is_refused_with_the_options(registry):
    from sare.errors import UnknownComponentError

    with pytest.raises(UnknownComponentError, match=r"unknown assembly 'gredy' at 'test.assembly.name'. Did you mean 'greedy'\? Available assemblies: greedy, tree"):
        registry.build("registrar", {"name": "fracture_match", "assembly": "gredy"}, key="test")
    with pytest.raises(ConfigError, match="invalid value at 'test.assembly.beam': must be >= 1, got 0"):
        registry.build("registrar", {"name": "fracture_match", "assembly": {"name": "greedy", "beam": 0}}, key="test")
    with pytest.raises(ConfigError, match="invalid value at 'test.assembly.starts': must be >= 1, got 0"):
        registry.build("registrar", {"name": "fracture_match", "assembly": {"name": "greedy", "starts": 0}}, key="test")
    with pytest.raises(ConfigError, match=r"unknown key 'test.assembly.starts'.*Valid keys: name, min_coverage"):
        registry.build("registrar", {"name": "fracture_match", "assembly": {"name": "tree", "starts": 3}}, key="test")
    with pytest.raises(ConfigError, match=r"unknown key 'test.beam'"):  # a greedy setting belongs in its node
        registry.build("registrar", {"name": "fracture_match", "beam": 2}, key="test")


def test_the_assembly_is_a_nested_node_resolved_with_its_defaults(registry):
    """``assembly`` takes a bare name or a node; resolution fills the nested defaults in (what
    ``resolved.yaml`` and the eval fingerprint see), and the build hands the registrar the built
    assembly with the node's settings."""
    from sare_registrars.greedy import Greedy
    from sare_registrars.tree import Tree

    resolved = registry.resolve("registrar", {"name": "fracture_match"}, key="test")
    assert resolved.params["assembly"] == {"name": "greedy", "min_mated_share": 0.05, "clear_margin": 0.1, "beam": 1, "starts": 5, "enough": 0.8,
                                          "incremental": False}
    node = {"name": "fracture_match", "assembly": {"name": "greedy", "starts": 2}}
    assert registry.resolve("registrar", node, key="test").params["assembly"]["starts"] == 2
    built = registry.build("registrar", node, key="test")
    assert isinstance(built.assembly, Greedy) and built.assembly.starts == 2 and built.assembly.beam == 1
    tree = registry.build("registrar", {"name": "fracture_match", "assembly": "tree"}, key="test")
    assert isinstance(tree.assembly, Tree) and tree.assembly.min_coverage == 0.3


@pytest.mark.parametrize("search", [{"beam": 1}, {"beam": 2}, {"starts": 4, "enough": 1.0}])
@pytest.mark.parametrize("family,pieces,seed", [("blob", 4, 2), ("box", 3, 0)])
def test_greedy_assembly_needs_no_partner_labels(registry, family, pieces, seed, search):
    """Given only which samples are fracture surface (no partner labels), the greedy assembly
    registers each fragment against what the placed ones leave exposed and recovers every pose,
    alone, as a beam over partial assemblies, or grown from every fragment in turn (the poses then
    come back in the anchor's frame)."""
    _, sample, surfaces, probs = _instance(registry, family, pieces, seed)
    registrar = registry.build("registrar", {"name": "fracture_match", "assembly": {"name": "greedy", **search}}, key="test")
    reg = registrar.register(surfaces, probs, sample.contact, sample.anchor, seed=0)
    extent = float(np.ptp(np.concatenate([s.points for s in surfaces]), axis=0).max())
    for i in range(pieces):
        angle, shift = _errors(sample, reg, i)
        assert reg.placed[i] and angle < 2.0 and shift < 1e-2 * extent, (i, angle, shift)
    kept = [e for e in reg.edges if e.kept]
    assert len(kept) == pieces - 1 and reg.subassemblies == [list(range(pieces))]


def test_restarts_keep_the_start_whose_assembly_mates_most(registry):
    """Grown from each fragment in turn, the assembly that mates the largest share of all fracture
    area is returned, rebased so that the anchor stays at identity; a start whose assembly never
    reaches the anchor is ignored."""
    from sare_registrars.greedy import greedy_assembly, restarted_assembly, sample_area
    from sare_registrars.pairwise import PreparedFragment

    _, sample, surfaces, probs = _instance(registry, "blob", 4, 2)
    r = registry.build("registrar", {"name": "fracture_match"}, key="test")
    frags = [PreparedFragment.build(s.points, s.normals, np.asarray(p), r.fracture_threshold, r.crease_angle, r.min_patch_share)
             for s, p in zip(surfaces, probs)]
    contact, anchor = sample.contact.astype(float), sample.anchor
    settings = (r.contact_threshold, r.assembly.min_mated_share, r.max_penetration, r.assembly.clear_margin, 1)
    poses, placements, value = restarted_assembly(frags, contact, anchor, r.pair, np.random.default_rng(0), *settings, 4, 2.0)
    rng = np.random.default_rng(0)
    runs = {anchor: greedy_assembly(frags, contact, [anchor], r.pair, rng, *settings)}
    area = [float(sample_area(f)[f.fracture].sum()) for f in frags]
    others = sorted((f for f in range(4) if f != anchor), key=lambda f: -area[f])
    for start, seed in zip(others, rng.integers(0, 2**63 - 1, size=3)):
        runs[start] = greedy_assembly(frags, contact, [start], r.pair, np.random.default_rng(seed), *settings)
    best = anchor
    for start in others:  # a later start wins only by mating more, and only when it reaches the anchor
        if anchor in runs[start][0] and runs[start][2] > runs[best][2]:
            best = start
    assert value == runs[best][2] == max(run[2] for run in runs.values() if anchor in run[0])
    np.testing.assert_allclose(poses[anchor], np.eye(4), atol=1e-9)
    frame = np.linalg.inv(runs[best][0][anchor])
    for f, pose in runs[best][0].items():
        np.testing.assert_allclose(poses[f], frame @ pose, atol=1e-9)
    assert sorted(p.fragment for p in placements if p.fragment in poses) == sorted(f for f in poses if f != anchor)
    for p in placements:
        if p.fragment in poses:
            np.testing.assert_allclose(p.pose, poses[p.fragment], atol=1e-9)


def _prepared(r, surfaces, probs):
    from sare_registrars.pairwise import PreparedFragment

    return [PreparedFragment.build(s.points, s.normals, np.asarray(p), r.fracture_threshold, r.crease_angle, r.min_patch_share)
            for s, p in zip(surfaces, probs)]


def test_mated_share_is_the_fracture_area_that_touches_a_placed_neighbour(registry):
    """At the true poses nearly all fracture area of a 3-piece box mates; with one fragment moved
    away its own fracture area and what it covered on the others no longer do; a lone fragment
    mates nothing."""
    from sare_registrars.greedy import mated_share, sample_area

    _, sample, surfaces, probs = _instance(registry, "box", 3, 0)
    r = registry.build("registrar", {"name": "fracture_match"}, key="test")
    frags = _prepared(r, surfaces, probs)
    areas = [sample_area(f) for f in frags]
    tol = r.tolerance * max(f.spacing for f in frags)
    truth = {i: sample.gt_rel[i] for i in range(3)}
    assert mated_share(frags, areas, truth, tol) > 0.9
    moved_away = dict(truth)
    moved_away[1] = truth[1].copy()
    moved_away[1][:3, 3] += 10.0
    total = sum(float(a[f.fracture].sum()) for a, f in zip(areas, frags))
    lost = float(areas[1][frags[1].fracture].sum()) / total
    assert mated_share(frags, areas, moved_away, tol) < mated_share(frags, areas, truth, tol) - lost + 1e-9
    assert mated_share(frags, areas, {0: truth[0]}, tol) == 0.0


def test_searches_keep_the_search_whose_assembly_mates_most(registry):
    """``searches: N`` runs N whole searches, the first from the object's seed (so ``searches: 1``
    is the single search) and the others from streams spawned from it, and returns the one whose
    final poses mate the largest share of all fracture area."""
    from sare_registrars.greedy import mated_share, sample_area

    _, sample, surfaces, probs = _instance(registry, "blob", 4, 2)
    from sare_registrars.assembly import Context

    settings = {"name": "fracture_match", "assembly": {"name": "greedy", "starts": 1}, "random_rotations": 8, "region_rotations": 60, "twists": 6}
    r = registry.build("registrar", {**settings, "searches": 3}, key="test")
    reg = r.register(surfaces, probs, sample.contact, sample.anchor, seed=7)
    frags = _prepared(r, surfaces, probs)
    areas = [sample_area(f) for f in frags]
    tol = r.tolerance * max(f.spacing for f in frags)
    contact = 0.5 * (sample.contact + sample.contact.T)
    streams = [np.random.default_rng(7)] + [np.random.default_rng(s) for s in np.random.SeedSequence(7).spawn(2)]
    context = Context(r.pair, r.contact_threshold, r.max_penetration, tol)
    found = [r._search(frags, contact, [sample.anchor], context, rng)[0] for rng in streams]
    shares = [mated_share(frags, areas, poses, tol) for poses in found]
    best = found[int(np.argmax(shares))]
    assert sorted(best) == sorted(np.flatnonzero(reg.placed).tolist())
    for f, pose in best.items():
        np.testing.assert_array_equal(reg.rotations[f], pose[:3, :3])
        np.testing.assert_array_equal(reg.translations[f], pose[:3, 3])
    one = registry.build("registrar", {**settings, "searches": 1}, key="test").register(surfaces, probs, sample.contact, sample.anchor, seed=7)
    assert sorted(found[0]) == sorted(np.flatnonzero(one.placed).tolist())
    for f, pose in found[0].items():
        np.testing.assert_array_equal(one.rotations[f], pose[:3, :3])
    with pytest.raises(ConfigError, match="invalid value at 'test.searches': must be >= 1, got 0"):
        registry.build("registrar", {"name": "fracture_match", "searches": 0}, key="test")


class _PlaceAnchorOnly:
    """A registrar that places nothing but the anchor (fixed input) with a marker pose."""

    def register(self, surfaces: list[SurfacePoints], frac_prob, contact_prob, anchor, fixed=(), seed=0, partner_prob=None):
        from sare.interfaces import Registration

        k = len(surfaces)
        placed = np.zeros(k, bool)
        placed[anchor] = True
        return Registration(np.tile(np.eye(3), (k, 1, 1)), np.zeros((k, 3)), placed, placed.astype(float), [], [[anchor]])


def test_unplaced_fragments_take_the_generative_pose(registry, batch_and_samples):
    """The inference path keeps the flow's pose for every fragment the registrar did not place."""

    samples, batch = batch_and_samples
    model = tiny_model(registry, ["fracture", "contact"])
    sampler = registry.build("sampler", {"name": "euler", "steps": 3}, key="test")
    flow, _ = infer(model, batch, samples, Pipeline(sampler), seed=0, indices=list(range(len(samples))))
    with_reg, _ = infer(model, batch, samples, Pipeline(sampler, registrar=_PlaceAnchorOnly()), seed=0, indices=list(range(len(samples))))
    for s, a, b in zip(samples, flow, with_reg):
        free = [i for i in range(len(s.counts)) if i != s.anchor]
        np.testing.assert_allclose(b.rotations[free], a.rotations[free])
        np.testing.assert_allclose(b.translations[free], a.translations[free])
        np.testing.assert_allclose(b.rotations[s.anchor], np.eye(3))
        assert b.registration is not None and b.registration.placed.sum() == 1


def test_worker_processes_give_the_same_registrations(registry, batch_and_samples):
    """``eval.workers``: the registrar run in spawned worker processes gives exactly the
    registrations it gives in the main process (each object is seeded by its index)."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    samples, batch = batch_and_samples
    model = tiny_model(registry, ["fracture", "contact"])
    sampler = registry.build("sampler", {"name": "euler", "steps": 2}, key="test")
    registrar = registry.build("registrar", {"name": "fracture_match", "random_rotations": 16, "twists": 8, "contact_threshold": 0.0}, key="test")
    indices = list(range(len(samples)))
    here, _ = infer(model, batch, samples, Pipeline(sampler, registrar=registrar), seed=0, indices=indices)
    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as pool:
        there, _ = infer(model, batch, samples, Pipeline(sampler, registrar=registrar, executor=pool), seed=0, indices=indices)
    assert any(o.registration.placed.sum() > 1 for o in here)  # something beyond the anchor was registered
    for a, b in zip(here, there):
        np.testing.assert_array_equal(a.registration.placed, b.registration.placed)
        np.testing.assert_array_equal(a.rotations, b.rotations)
        np.testing.assert_array_equal(a.translations, b.translations)
        np.testing.assert_array_equal(a.registration.confidence, b.registration.confidence)


def test_a_registrar_workers_cannot_receive_is_refused_in_one_line(registry, batch_and_samples):
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    from sare.errors import SareError

    class Local(_PlaceAnchorOnly):  # defined in a function: pickle cannot find it by name
        pass

    samples, batch = batch_and_samples
    model = tiny_model(registry, ["fracture", "contact"])
    sampler = registry.build("sampler", {"name": "euler", "steps": 2}, key="test")
    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as pool:
        with pytest.raises(SareError, match="eval.workers.*Local.*set eval.workers=1"):
            infer(model, batch, samples, Pipeline(sampler, registrar=Local(), executor=pool), seed=0, indices=list(range(len(samples))))
