"""The facet prior: fracture probability from how sharply a mesh's faces turn, for pieces broken
along a tetrahedral mesh as Breaking Bad's are."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from conftest import RecordingRegistrar, fractured, tiny_model

from sare.errors import ConfigError
from sare.fragments import Fragment, FragmentSet
from sare.geometry.facets import facet_defect, facet_roughness
from sare.registrar_inputs import facet_field, facet_probability
from sare.settings import FacetPrior, InferenceSettings


def test_a_cubes_faces_turn_sixty_degrees_on_average():
    """Each triangle of a cube has one coplanar neighbour (0°) and two across an edge (90°)."""
    cube = trimesh.creation.box()
    np.testing.assert_allclose(facet_roughness(cube.vertices, cube.faces, rings=0), 60.0, atol=1e-9)
    np.testing.assert_allclose(facet_roughness(cube.vertices, cube.faces, rings=3), 60.0, atol=1e-9)  # every face alike


def test_a_smooth_sphere_is_smooth_and_a_jagged_one_is_rough():
    sphere = trimesh.creation.icosphere(subdivisions=4)
    assert facet_roughness(sphere.vertices, sphere.faces).max() < 5.0
    rng = np.random.default_rng(0)
    jagged = sphere.vertices * (1 + 0.04 * rng.standard_normal((len(sphere.vertices), 1)))
    assert np.median(facet_roughness(jagged, sphere.faces)) > 20.0


def _tube(sections: int = 5, rings: int = 5) -> trimesh.Trimesh:
    """An open, coarsely tessellated cylinder (a bottle's neck): developable, with straight borders once unrolled."""
    angles = 2 * np.pi * np.arange(sections) / sections
    verts = np.array([[np.cos(a), np.sin(a), z] for z in np.linspace(0.0, 1.0, rings) for a in angles])
    faces = []
    for r in range(rings - 1):
        for s in range(sections):
            a, b, c, d = r * sections + s, r * sections + (s + 1) % sections, (r + 1) * sections + s, (r + 1) * sections + (s + 1) % sections
            faces += [[a, b, d], [a, d, c]]
    return trimesh.Trimesh(verts, np.array(faces), process=False)


def test_the_angle_defect_of_a_cube_and_of_a_coarse_tube():
    """A cube's corners leave 2 pi - 3 pi / 2 = 90° each; a pentagonal tube turns 72° across its
    vertical edges (24° or more in a face's mean over its neighbours) but, being
    developable, leaves no angle at any vertex (its borders unroll straight): the roughness takes
    it for fracture surface, the defect does not, and ``both`` follows the defect."""
    cube = trimesh.creation.box()
    np.testing.assert_allclose(facet_defect(cube.vertices, cube.faces, rings=0), 90.0, atol=1e-9)
    tube = _tube()
    np.testing.assert_allclose(facet_defect(tube.vertices, tube.faces, rings=2), 0.0, atol=1e-9)
    assert facet_roughness(tube.vertices, tube.faces).min() > 22.0
    rough = facet_probability(tube.vertices, tube.faces, FacetPrior(cue="roughness"))
    both = facet_probability(tube.vertices, tube.faces, FacetPrior(cue="both"))
    assert rough.min() > 0.5 and both.max() < 0.05
    sphere = trimesh.creation.icosphere(subdivisions=4)
    jagged = sphere.vertices * (1 + 0.04 * np.random.default_rng(0).standard_normal((len(sphere.vertices), 1)))
    assert facet_defect(sphere.vertices, sphere.faces).max() < 2.0 and np.median(facet_defect(jagged, sphere.faces)) > 8.0
    with pytest.raises(ConfigError, match="eval.facet_prior.cue: 'curvature' is not one of roughness, defect, both"):
        FacetPrior(cue="curvature")


def _half_jagged_object(registry):
    """A two-piece box whose cut faces are made jagged: the prior must find them."""
    fs = fractured(registry, "box", 2, seed=0, fracturer="voronoi")
    rng = np.random.default_rng(1)
    frags = []
    for f in fs.fragments:
        mesh = trimesh.Trimesh(f.vertices, f.faces, process=False).subdivide().subdivide()
        near = np.min([np.linalg.norm(mesh.vertices[:, None] - o.vertices[None, ::25], axis=2).min(1) for o in fs.fragments if o is not f], 0)
        cut = near < 1e-3
        verts = mesh.vertices + cut[:, None] * 0.01 * rng.standard_normal(mesh.vertices.shape)
        frags.append(Fragment(f.name, verts, np.asarray(mesh.faces)))
    return FragmentSet(fs.name, frags, fs.poses), cut


def test_facet_field_marks_jagged_faces_and_keeps_the_heads_on_point_clouds(registry):
    from sare.data.preprocess import pose_object, sample_object

    fs, _ = _half_jagged_object(registry)
    cloud = Fragment("cloud", fs.fragments[1].vertices, None)
    mixed = FragmentSet(fs.name, [fs.fragments[0], cloud], fs.poses)
    alloc = registry.build("allocator", {"name": "area", "min_per_part": 8}, key="test")
    sample = pose_object(sample_object(mixed, alloc, 64, np.random.default_rng(0)), np.random.default_rng(1))
    heads = lambda i, p: np.full(len(p), 0.25)  # noqa: E731
    mesh_index = sample.names.index(fs.fragments[0].name)
    verts = fs.fragments[0].vertices
    centres = (verts[fs.fragments[0].faces].mean(1) - sample.input_center[mesh_index]) @ sample.input_rot[mesh_index].T / sample.scale
    rough = facet_roughness(verts, fs.fragments[0].faces)
    replace = facet_field(mixed, sample, FacetPrior(threshold_deg=15.0, width_deg=2.0), heads)
    got = replace(mesh_index, centres)
    expected = 1 / (1 + np.exp(-(rough - 15.0) / 2.0))
    np.testing.assert_allclose(got, expected, atol=1e-12)
    assert got[rough > 25].mean() > 0.9 and got[rough < 5].mean() < 0.05
    both = facet_field(mixed, sample, FacetPrior(threshold_deg=15.0, width_deg=2.0, combine="max"), heads)
    np.testing.assert_allclose(both(mesh_index, centres), np.maximum(expected, 0.25), atol=1e-12)
    np.testing.assert_allclose(replace(1 - mesh_index, np.zeros((5, 3))), 0.25)  # the cloud: the heads' value


def test_the_registrar_receives_the_facet_prior(registry):
    """With ``eval.facet_prior`` the registrar's fracture probabilities on mesh pieces are the
    prior's, not the heads' (no dead wiring)."""
    from sare.data.preprocess import pose_object, sample_object
    from sare.data.sample import collate
    from sare.inference import Pipeline, infer

    fs, _ = _half_jagged_object(registry)
    alloc = registry.build("allocator", {"name": "area", "min_per_part": 8}, key="test")
    sample = pose_object(sample_object(fs, alloc, 64, np.random.default_rng(0)), np.random.default_rng(1))
    model = tiny_model(registry, ["fracture", "contact"])
    sampler = registry.build("sampler", {"name": "euler", "steps": 2}, key="test")
    seen = {}
    for prior in (None, FacetPrior(threshold_deg=15.0, width_deg=2.0)):
        recording = RecordingRegistrar()
        pipeline = Pipeline(sampler, registrar=recording, structure_time=1.0, points=300, extra=0, facet_prior=prior)
        infer(model, collate([sample]), [sample], pipeline, seed=0, indices=[0], fragment_sets=[fs])
        (surfaces, frac, _), = recording.seen
        seen[prior is None] = (surfaces, frac)
    (surfaces, with_prior), (_, heads_only) = seen[False], seen[True]
    assert not np.allclose(np.concatenate(with_prior), np.concatenate(heads_only))
    field = facet_field(fs, sample, FacetPrior(threshold_deg=15.0, width_deg=2.0), lambda i, p: np.zeros(len(p)))
    for i, surf in enumerate(surfaces):
        np.testing.assert_allclose(with_prior[i], field(i, surf.points), atol=1e-12)


@pytest.mark.parametrize("node, message", [
    ({"threshold": 20}, "unknown key 'eval.facet_prior.threshold'"),
    ({"combine": "mean"}, "eval.facet_prior.combine: 'mean' is not one of replace, max"),
    ({"use": "sometimes"}, "eval.facet_prior.use: 'sometimes' is not one of always, fallback"),
    ({"confident": 1.5}, "'eval.facet_prior.confident' must be <= 1"),
    ({"width_deg": 0}, "'eval.facet_prior.width_deg' must be > 0"),
    ("yes", "eval.facet_prior must be null, true or a mapping"),
])
def test_bad_facet_prior_settings_are_one_line(node, message):
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(".", r"\.")):
        FacetPrior.from_node(node)


def test_facet_prior_settings_build_the_pipeline(registry):
    from sare.inference import Pipeline

    model = tiny_model(registry, ["fracture", "contact"])
    on = Pipeline.from_settings(InferenceSettings(facet_prior={"threshold_deg": 20.0}), registry, model)
    assert on.facet_prior == FacetPrior(threshold_deg=20.0)
    assert Pipeline.from_settings(InferenceSettings(facet_prior=True), registry, model).facet_prior == FacetPrior()
    assert Pipeline.from_settings(InferenceSettings(), registry, model).facet_prior is None


def test_assemble_flag_switches_the_prior_and_keeps_a_runs_own_values():
    from sare.assemble import lay_over

    on, flags = lay_over(InferenceSettings(), facet_prior=True)
    assert FacetPrior.from_node(on.facet_prior) == FacetPrior() and flags == ["--facet-prior"]
    own = InferenceSettings(facet_prior={"threshold_deg": 30.0, "use": "fallback"})
    assert FacetPrior.from_node(lay_over(own, facet_prior=True)[0].facet_prior) == FacetPrior(threshold_deg=30.0, use="always")
    off, flags = lay_over(own, facet_prior=False)
    assert off.facet_prior is None and flags == ["--no-facet-prior"]
    assert lay_over(own)[0].facet_prior == {"threshold_deg": 30.0, "use": "fallback"}
