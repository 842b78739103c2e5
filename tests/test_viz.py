"""Views of an assembly: the GLB scene, the preview, the fracture PLY and the contact graph."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sare.cli.main import main
from sare.fragments import Fragment
from sare.viz.colors import PALETTE, probability_rgba
from sare.viz.contacts import KEPT_COLOR, REJECTED_COLOR, UNDECIDED_COLOR, contact_figure, write_contacts
from sare.viz.fracture import write_fracture_ply
from sare.viz.scene import write_glb

TINY_MODEL = {
    "encoder": {"name": "shapevae", "width": 32, "heads": 2, "num_layers": 1, "embed_dim": 16, "num_freqs": 4, "frozen": False},
    "backbone": {"name": "dit", "width": 32, "num_layers": 2, "heads": 2, "ff_mult": 2, "time_dim": 32, "fourier_freqs": 4},
    "heads": ["fracture", "contact"], "head_layer": 1, "max_parts": 8, "fourier_freqs": 4,
}
TINY_META = {"model": TINY_MODEL, "timestep": "uniform",
             "data": {"queries": 96, "dense_per_query": 3, "min_dense": 64, "allocator": {"name": "area", "min_per_part": 8},
                      "max_parts": 8, "frac_tau": None, "contact_min_queries": 3, "canonical": "none"}}


def _pose(seed: int) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=seed).as_matrix()
    T[:3, 3] = np.random.default_rng(seed).normal(size=3)
    return T


@pytest.fixture
def assembled(registry, tmp_path):
    """`sare assemble --gt` on a scrambled 3-piece object with a tiny checkpoint (both heads)."""
    from conftest import fractured

    from sare.data.mesh_io import save_mesh
    from sare.data.scramble import scramble_fracture
    from sare.model.build import build_model
    from sare.model.checkpoint import save_weights

    fs = fractured(registry, "blob", 3, seed=5, fracturer="voronoi")
    for f in fs.fragments:
        save_mesh(f, tmp_path / "src" / f"{f.name}.obj")
    scramble_fracture(tmp_path / "src", tmp_path / "inst", seed=7)
    save_weights(tmp_path / "model.safetensors", build_model(TINY_MODEL, registry), TINY_META)
    out = tmp_path / "result"
    rc = main(["assemble", str(tmp_path / "inst"), "--checkpoint", str(tmp_path / "model.safetensors"), "--out", str(out),
               "--gt", str(tmp_path / "inst" / "gt_poses.json")])
    assert rc == 0
    return out


def test_assemble_glb_has_one_node_per_fragment_with_its_pose(assembled):
    import trimesh

    poses = {f["name"]: np.array(f["transform"]) for f in json.loads((assembled / "poses.json").read_text())["fragments"]}
    scene = trimesh.load(assembled / "assembled.glb", force="scene")
    nodes = scene.graph.nodes_geometry
    assert sorted(nodes) == sorted(poses) and len(nodes) == 3
    for name, T in poses.items():
        placed, geom = scene.graph[name]
        np.testing.assert_allclose(placed, T, atol=1e-5)
        assert len(scene.geometry[geom].vertices) > 0
    assert len(trimesh.load(assembled / "gt.glb", force="scene").graph.nodes_geometry) == 3


def test_assemble_writes_a_preview_with_every_fragment_colour(assembled):
    from matplotlib.image import imread

    img = imread(assembled / "preview.png")[..., :3]
    assert img.shape[0] > 900 and img.shape[1] > 700  # three rows (input, assembly, ground truth) x two views
    for i in range(3):
        close = np.abs(img - PALETTE[i] / 255.0).max(-1) < 0.12
        assert close.sum() > 200, f"fragment {i}'s colour is missing from the preview"
    import trimesh

    cloud = trimesh.load(assembled / "fracture.ply")
    prob = cloud.metadata["_ply_raw"]["vertex"]["data"]["fracture_probability"]
    assert len(cloud.vertices) == TINY_META["data"]["queries"] and 0 <= prob.min() <= prob.max() <= 1
    np.testing.assert_array_equal(cloud.colors, probability_rgba(prob))
    assert (assembled / "contacts.png").stat().st_size > 0
    assert (assembled / "assembled.ply").stat().st_size > 0


def test_glb_transforms_survive_the_round_trip(tmp_path):
    import trimesh

    box = trimesh.creation.box()
    frags = [Fragment(f"p{i}.obj", np.asarray(box.vertices) + i, np.asarray(box.faces)) for i in range(4)]
    frags.append(Fragment("cloud.ply", np.random.default_rng(0).normal(size=(50, 3))))
    poses = {f.name: _pose(i) for i, f in enumerate(frags)}
    scene = trimesh.load(write_glb(tmp_path / "a.glb", frags, poses), force="scene")
    assert sorted(scene.graph.nodes_geometry) == sorted(poses)
    for name, T in poses.items():
        np.testing.assert_allclose(scene.graph[name][0], T, atol=1e-6)


def test_fracture_colours_follow_the_probabilities(tmp_path):
    import trimesh

    rng = np.random.default_rng(0)
    points, prob = rng.normal(size=(200, 3)), rng.random(200)
    cloud = trimesh.load(write_fracture_ply(tmp_path / "fracture.ply", points, prob))
    np.testing.assert_allclose(cloud.vertices, points, atol=1e-6)
    stored = cloud.metadata["_ply_raw"]["vertex"]["data"]["fracture_probability"]
    np.testing.assert_allclose(stored, prob, atol=1e-7)
    np.testing.assert_array_equal(cloud.colors, probability_rgba(stored))
    brightness = cloud.colors[np.argsort(prob), :3].astype(float) @ [0.299, 0.587, 0.114]
    assert np.all(np.diff(brightness) >= -1.0), "viridis brightness must rise with the probability"
    assert brightness[-1] - brightness[0] > 150


def test_contact_graph_draws_kept_edges_solid_and_rejected_dashed_with_reasons(tmp_path):
    names = ["a", "b", "c", "d"]
    contact = np.full((4, 4), 0.2)
    contact[0, 1] = contact[1, 0] = 0.9
    verification = {"candidates": [[0, 1, 0.9], [1, 2, 0.7], [2, 3, 0.6]], "kept": [[0, 1]],
                    "rejected": [{"edge": [1, 2], "reason": "penetration"}, {"edge": [2, 3], "reason": "no fracture match"}],
                    "stable": [0, 1]}
    registration = {"placed": [0, 1], "edges": [{"edge": [0, 1], "kept": True, "reason": "fit", "contact_prob": 0.9},
                                               {"edge": [0, 3], "kept": False, "reason": "rmse too high", "contact_prob": 0.4}]}
    fig = contact_figure(names, contact, registration, verification)
    reg_ax, ver_ax = fig.axes
    for ax, kept, rejected, reasons in ((reg_ax, 1, 1, ["rmse too high"]), (ver_ax, 1, 2, ["penetration", "no fracture match"])):
        styles = [(line.get_linestyle(), line.get_color()) for line in ax.lines]
        assert styles.count(("-", KEPT_COLOR)) == kept and styles.count(("--", REJECTED_COLOR)) == rejected
        widths = sorted(line.get_linewidth() for line in ax.lines)
        text = " ".join(t.get_text().replace("\n", " ") for t in ax.texts)
        assert all(r in text for r in reasons) and "p=0.90" in text
        assert widths[-1] > widths[0]  # the 0.9 edge is the widest
    assert "1 kept, 2 rejected" in ver_ax.get_title()
    # the registrar's panel draws the whole predicted graph (the 4 other pairs, p = 0.2) in grey
    assert [c for _, c in ((line.get_linestyle(), line.get_color()) for line in reg_ax.lines)].count(UNDECIDED_COLOR) == 4
    assert reg_ax.get_title() == "registrar: 1 used, 1 rejected, 4 more predicted"
    assert write_contacts(tmp_path / "c.png", names, contact, registration, verification).stat().st_size > 0
    assert write_contacts(tmp_path / "none.png", names) is None


def test_evaluator_gallery_shows_the_worst_objects(registry, objects, tmp_path):
    import trimesh
    from test_dataset import ListReader

    from sare.data.dataset import FragmentDataset, PrepConfig
    from sare.eval.evaluator import evaluate
    from sare.inference import Pipeline
    from sare.model.build import build_model

    alloc = registry.build("allocator", {"name": "area", "min_per_part": 8}, key="data.allocator")
    dataset = FragmentDataset(ListReader(objects), alloc, PrepConfig(queries=96, dense_per_query=3), train=False)
    sampler = registry.build("sampler", {"name": "euler", "steps": 2}, key="eval.sampler")
    evaluate(build_model(TINY_MODEL, registry), dataset, Pipeline(sampler), tmp_path, progress=False, gallery=2)
    rows = [json.loads(line) for line in (tmp_path / "results.jsonl").read_text().splitlines()]
    order = sorted(rows, key=lambda r: (r["PA"], -r["CD"]))[:2]
    page = (tmp_path / "gallery.md").read_text()
    assert [line.split(" | ")[1] for line in page.splitlines() if line.startswith("| 1 ") or line.startswith("| 2 ")] == [r["name"] for r in order]
    for rank, row in enumerate(order, start=1):
        folder = tmp_path / "gallery" / f"{rank:02d}_{row['name']}"
        assert f"gallery/{folder.name}/preview.png" in page and (folder / "preview.png").stat().st_size > 0
        for glb, key in (("assembled.glb", "pred_poses"), ("gt.glb", "gt_poses")):
            scene = trimesh.load(folder / glb, force="scene")
            assert sorted(scene.graph.nodes_geometry) == sorted(row["names"])
            for name, T in zip(row["names"], row[key], strict=True):
                np.testing.assert_allclose(scene.graph[name][0], T, atol=1e-4)


def test_refine_run_draws_the_verifier_decisions(assembled, tmp_path):
    from sare.viz.contacts import verifier_edges

    out = tmp_path / "refined"
    inst = tmp_path / "inst"
    assert main(["assemble", str(inst), "--checkpoint", str(tmp_path / "model.safetensors"), "--out", str(out), "--refine"]) == 0
    report = json.loads((out / "report.json").read_text())
    verification = report["verification"]
    edges = verifier_edges(verification, np.asarray(report["contact_probability"]))
    assert len(edges) == len(verification["candidates"]) > 0
    fig = contact_figure(report["fragment_order"], report["contact_probability"], None, verification)
    (ax,) = fig.axes
    styles = [line.get_linestyle() for line in ax.lines]
    assert styles.count("-") == len(verification["kept"]) and styles.count("--") == len(verification["rejected"])
    assert all(r["reason"].split()[0] in " ".join(t.get_text() for t in ax.texts) for r in verification["rejected"])
    assert "SARe-Refine verifier" in ax.get_title() and (out / "contacts.png").stat().st_size > 0
