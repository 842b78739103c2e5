"""Fragment-embedding slots: training with drawn slots trains every slot, so one checkpoint takes
any K up to ``model.max_parts``; more pieces than that are refused in one line."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh
import yaml

from sare.data.mesh_io import save_mesh
from sare.data.sample import collate
from sare.testing.fixtures import fractured, make_batch

MAX_PARTS = 20


def _model(registry, max_parts: int = MAX_PARTS):
    from sare.model.build import build_model

    node = {"encoder": {"name": "shapevae", "width": 32, "heads": 2, "num_layers": 1, "embed_dim": 16, "num_freqs": 4, "checkpoint": None},
            "backbone": {"name": "dit", "width": 32, "num_layers": 2, "heads": 2, "ff_mult": 2, "time_dim": 32, "fourier_freqs": 4},
            "heads": ["fracture", "contact"], "head_layer": 1, "max_parts": max_parts, "fourier_freqs": 4}
    torch.manual_seed(0)
    return node, build_model(node, registry)


def _slot_gradient(model, batch) -> np.ndarray:
    """(max_parts,) gradient norm each slot embedding receives from one loss on ``batch``."""
    model.zero_grad(set_to_none=True)
    g = torch.Generator().manual_seed(0)
    terms = model.loss(batch, torch.randn(batch.num_queries, 3, generator=g), torch.full((batch.num_objects,), 0.5))
    terms["loss"].backward()
    return model.part_embed.weight.grad.norm(dim=1).numpy()


def test_drawn_slots_are_distinct_per_object_and_reproducible(registry):
    _, model = _model(registry)
    samples, batch = make_batch(registry, [fractured(registry, "box", 4, seed=0), fractured(registry, "bowl", 3, seed=1)])
    draw = lambda s: model.draw_slots(batch, [torch.Generator().manual_seed(s + b) for b in range(2)]).part_slot  # noqa: E731
    slots = draw(0)
    assert slots.shape == (7,) and int(slots.max()) < MAX_PARTS
    assert len(set(slots[:4].tolist())) == 4 and len(set(slots[4:].tolist())) == 3
    assert torch.equal(draw(0), slots) and not torch.equal(draw(5), slots)
    assert torch.equal(batch.slots, batch.part_local)  # not drawn: fragment i takes slot i


def test_drawn_slots_train_slots_beyond_the_training_k(registry):
    """K = 3 objects: ordered slots leave slots 3..19 without gradient; drawn slots over many
    steps reach every one of them."""
    _, model = _model(registry)
    model.train()
    _, batch = make_batch(registry, [fractured(registry, "box", 3, seed=0)])
    ordered = _slot_gradient(model, batch)
    assert (ordered[:3] > 0).all() and (ordered[3:] == 0).all()
    reached = np.zeros(MAX_PARTS, bool)
    for step in range(40):
        reached |= _slot_gradient(model, model.draw_slots(batch, [torch.Generator().manual_seed(step)])) > 0
    assert reached.all()


def test_slots_default_to_drawn_and_unknown_orders_are_refused():
    from sare.errors import ConfigError
    from sare.settings import TrainSettings

    assert TrainSettings().slots == "drawn"

    with pytest.raises(ConfigError, match="train.slots: 'shuffled' is not one of drawn, ordered"):
        TrainSettings(slots="shuffled")


def _write_pieces(fs, folder: Path) -> None:
    folder.mkdir(parents=True)
    rng = np.random.default_rng(3)
    from sare.geometry.rotations import random_rotation

    for frag in fs.fragments:
        rot = random_rotation(rng)
        save_mesh(trimesh.Trimesh(frag.vertices @ rot.T + rng.normal(size=3), frag.faces, process=False), folder / f"{frag.name}.obj")


def _checkpoint(registry, path: Path, max_parts: int) -> None:
    from sare.model.checkpoint import save_weights

    node, model = _model(registry, max_parts)
    meta = {"model": node, "timestep": "uniform",
            "data": {"queries": 320, "dense_per_query": 2, "min_dense": 32, "allocator": {"name": "area", "min_per_part": 8},
                     "max_parts": max_parts, "frac_tau": None, "contact_min_queries": 3, "canonical": "none"}}
    save_weights(path, model, meta)


@pytest.mark.parametrize("pieces", [20])
def test_assemble_takes_more_pieces_than_training_saw_and_refuses_beyond_max_parts(registry, tmp_path, pieces, capsys):
    from sare.cli.main import main

    fs = fractured(registry, "blob", pieces, seed=2, fracturer="voronoi")
    assert len(fs.fragments) == pieces
    _write_pieces(fs, tmp_path / "pieces")
    _checkpoint(registry, tmp_path / "wide.safetensors", MAX_PARTS)
    code = main(["assemble", str(tmp_path / "pieces"), "--checkpoint", str(tmp_path / "wide.safetensors"), "--no-registrar",
                 "--out", str(tmp_path / "out")])
    assert code == 0
    poses = json.loads((tmp_path / "out" / "poses.json").read_text())
    assert len(poses["fragments"]) == pieces
    _checkpoint(registry, tmp_path / "narrow.safetensors", 8)
    code = main(["assemble", str(tmp_path / "pieces"), "--checkpoint", str(tmp_path / "narrow.safetensors"), "--no-registrar",
                 "--out", str(tmp_path / "out2")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1
    assert f"{pieces} fragments, but" in err[0] and "supports at most 8 (model.max_parts)" in err[0] and f"max_parts >= {pieces}" in err[0]
    assert not (tmp_path / "out2").exists()


def test_collate_leaves_slots_to_the_index(registry):
    samples, _ = make_batch(registry, [fractured(registry, "box", 3, seed=0)])
    assert collate(samples).part_slot is None


@pytest.mark.slow
def test_twenty_pieces_go_through_the_registrar_the_verifier_and_the_views(registry, tmp_path):
    """K = 20 end to end with the registrar and SARe-Refine's verifier: every piece gets a rigid
    pose, the anchor stays where it was given, and the report and views cover all twenty."""
    from sare.cli.main import main
    from sare.data.poses import read_poses
    from sare.data.scramble import scramble_fracture

    pieces = 20
    fs = fractured(registry, "blob", pieces, seed=2, fracturer="voronoi")
    folder = tmp_path / "assembled"
    folder.mkdir()
    for frag in fs.fragments:
        save_mesh(trimesh.Trimesh(frag.vertices, frag.faces, process=False), folder / f"{frag.name}.obj")
    scramble_fracture(folder, tmp_path / "pieces", seed=0)
    _checkpoint(registry, tmp_path / "wide.safetensors", MAX_PARTS)
    point = tmp_path / "point"  # a point folder whose eval settings make the registrar's search short
    point.mkdir()
    search = {"name": "fracture_match", "twists": 2, "random_rotations": 2, "region_rotations": 8, "patch_pairs": 1, "refine_top": 1,
              "icp_iterations": 4, "sweeps": 1, "regroup": 0}
    (point / "resolved.yaml").write_text(yaml.safe_dump({"recipe": {"eval": {"registrar": search, "sampler": {"name": "euler", "steps": 4},
                                                                             "refine": True, "refine_sampler": {"name": "refine", "steps": 4}}}}))
    code = main(["assemble", str(tmp_path / "pieces"), "--run", str(point), "--checkpoint", str(tmp_path / "wide.safetensors"),
                 "--gt", str(tmp_path / "pieces" / "gt_poses.json"), "--out", str(tmp_path / "out")])
    assert code == 0
    poses = read_poses(tmp_path / "out" / "poses.json")
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert len(poses) == pieces
    for pose in poses.values():
        np.testing.assert_allclose(pose[:3, :3] @ pose[:3, :3].T, np.eye(3), atol=1e-6)
        assert np.linalg.det(pose[:3, :3]) > 0
    np.testing.assert_allclose(poses[report["anchor"]], np.eye(4), atol=1e-9)
    assert len(report["registration"]["confidence"]) == pieces and report["confidence"][report["anchor"]] == 1.0
    assert set(report["confidence"]) == set(poses) and all(0.0 <= c <= 1.0 for c in report["confidence"].values())
    assert "stable" in report["verification"] and isinstance(report["refined"], list)
    assert all(0 <= i < pieces for i in report["refined"]) and len(report["gt"]["fragments"]) == pieces
    for view in ("preview.png", "contacts.png"):
        assert (tmp_path / "out" / view).stat().st_size > 0
