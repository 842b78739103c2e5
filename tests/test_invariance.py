"""Assembly does not lean on a canonical frame or unit (issue 33 item 5).

- Scale: ``sare assemble`` on every input piece scaled by 0.01 or 100 gives the same poses up to
  that scale (``P' = S P S^-1``): everything the model and the registrar see is normalised by the
  pieces' own area.
- Rotation: the registrar (the part of the pipeline that turns pieces; the flow is not
  rotation-equivariant), at its defaults and told the true fracture surfaces, given every piece of a
  two-piece blob turned by one global rotation, the anchor too, returns
  the same assembly turned with it (``P' = G P G^-1``), and that assembly is right.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sare.data.mesh_io import load_fragment, save_mesh
from sare.fragments import Fragment
from sare.interfaces import SurfacePoints


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    """Degrees between two rotations (from the rotation vector: exact near zero, unlike arccos)."""
    return float(np.degrees(Rotation.from_matrix(a.T @ b).magnitude()))


@pytest.fixture(scope="module")
def instance(tmp_path_factory) -> tuple[Path, Path]:
    """(a scrambled three-piece box, a small untrained checkpoint)."""
    from conftest import fractured

    from sare.data.scramble import scramble_fracture
    from sare.model.build import build_model
    from sare.model.checkpoint import save_weights
    from sare.plugins import load_plugins

    tmp = tmp_path_factory.mktemp("invariance")
    registry = load_plugins().registry
    src = tmp / "fractured_0"
    for f in fractured(registry, "box", 3, seed=1, fracturer="planar").fragments:
        save_mesh(f, src / f"{f.name}.obj")
    scramble_fracture(src, tmp / "inst", seed=4)
    model_cfg = {
        "encoder": {"name": "shapevae", "width": 32, "heads": 2, "num_layers": 1, "embed_dim": 16, "num_freqs": 4, "frozen": False},
        "backbone": {"name": "dit", "width": 32, "num_layers": 2, "heads": 2, "ff_mult": 2, "time_dim": 32, "fourier_freqs": 4},
        "heads": ["fracture", "contact"], "head_layer": 1, "max_parts": 8, "fourier_freqs": 4,
    }
    meta = {"model": model_cfg, "timestep": "uniform", "sampler": {"name": "euler", "steps": 2},
            "data": {"queries": 96, "dense_per_query": 3, "min_dense": 64, "allocator": {"name": "area", "min_per_part": 8}, "max_parts": 8,
                     "frac_tau": None, "contact_min_queries": 3, "canonical": "none"}}
    save_weights(tmp / "model.safetensors", build_model(model_cfg, registry), meta)
    return tmp / "inst", tmp / "model.safetensors"


def _assemble(inst: Path, checkpoint: Path, out: Path) -> dict[str, np.ndarray]:
    from sare.assemble import assemble
    from sare.plugins import load_plugins

    return assemble([str(inst)], checkpoint, out, load_plugins().registry, seed=0, no_registrar=True).poses


@pytest.mark.parametrize("factor", [0.01, 100.0])
def test_assemble_is_invariant_to_the_unit(instance, tmp_path, factor):
    inst, checkpoint = instance
    reference = _assemble(inst, checkpoint, tmp_path / "ref")
    scaled = tmp_path / "scaled"
    for path in sorted(inst.glob("piece_*.obj")):
        frag = load_fragment(path)
        save_mesh(Fragment(path.name, frag.vertices * factor, frag.faces), scaled / path.name)
    moved = _assemble(scaled, checkpoint, tmp_path / "out")
    scale = np.diag([factor, factor, factor, 1.0])
    for name, pose in reference.items():
        expected = scale @ pose @ np.linalg.inv(scale)
        assert _angle(moved[name][:3, :3], expected[:3, :3]) < 1e-3, name
        assert np.allclose(moved[name][:3, 3], expected[:3, 3], atol=1e-5 * factor), (name, moved[name][:3, 3], expected[:3, 3])


def test_registrar_is_invariant_to_a_global_rotation():
    from conftest import fractured

    from sare.data.preprocess import pose_object, sample_object
    from sare.plugins import load_plugins
    from sare.registrar_inputs import ORACLE_BAND, fracture_of, input_frame_surfaces, oracle_partner

    registry = load_plugins().registry
    fs = fractured(registry, "blob", 2, seed=2, fracturer="rough")
    alloc = registry.build("allocator", {"name": "area", "min_per_part": 8}, key="test")
    sample = pose_object(sample_object(fs, alloc, 96, np.random.default_rng(0), 3), np.random.default_rng(1))
    surfaces = input_frame_surfaces(fs, sample, 1500, np.random.default_rng(2))
    partner = oracle_partner(sample, surfaces, ORACLE_BAND)
    partners = [partner(i, s.points) for i, s in enumerate(surfaces)]
    probs = [fracture_of(partner)(i, s.points) for i, s in enumerate(surfaces)]
    registrar = registry.build("registrar", {"name": "fracture_match"}, key="test")

    def register(turn: np.ndarray):
        turned = [SurfacePoints(s.points @ turn.T, s.normals @ turn.T) for s in surfaces]
        return registrar.register(turned, probs, sample.contact, sample.anchor, seed=0, partner_prob=partners)

    reference = register(np.eye(3))
    turn = Rotation.from_euler("xyz", [70, -40, 155], degrees=True).as_matrix()
    turned = register(turn)
    assert reference.placed.all() and turned.placed.all()
    errors = [(_angle(reference.rotations[i], sample.gt_rel[i][:3, :3]), np.linalg.norm(reference.translations[i] - sample.gt_rel[i][:3, 3]),
               _angle(turned.rotations[i], turn @ reference.rotations[i] @ turn.T), np.linalg.norm(turned.translations[i] - turn @ reference.translations[i]))
              for i in range(len(surfaces))]
    # right (the ground truth's input -> assembled poses, normalised units), and the same assembly turned: P' = G P G^-1
    assert all(r < 10.0 and t < 0.05 and dr < 1.0 and dt < 0.01 for r, t, dr, dt in errors), errors
