"""The ``modes`` fracturer (fracture modes of a tet mesh): watertight pieces that tile the object,
fracture faces shared exactly, K as asked, reproducible from the seed, usable from the CLI."""

from collections import Counter

import numpy as np
import pytest
import trimesh

from sare.cli.main import main
from sare.data.shapes import make_shape
from sare.plugins import load_plugins

#: coarse tets keep these tests fast; the physics is the same at the default resolution
COARSE = {"name": "modes", "tet_edge": 0.12, "max_tets": 1500}


def _fracturer(**overrides):
    return load_plugins().registry.build("fracturer", {**COARSE, **overrides}, key="fracturer")


@pytest.fixture(scope="module")
def blob():
    return make_shape("blob", np.random.default_rng(1))


@pytest.fixture(scope="module")
def fracturer():
    return _fracturer()  # one instance: its modes are computed once for the blob


@pytest.fixture(scope="module")
def broken(fracturer, blob):
    return fracturer.fracture(blob, 5, seed=11)


def _triangles(piece, faces):
    """Each face as the tuple of its vertex coordinates, rotated to start at the smallest vertex."""
    out = []
    for tri in piece.vertices[piece.faces[faces]]:
        rows = [tuple(v) for v in tri]
        start = rows.index(min(rows))
        out.append(tuple(rows[start:] + rows[:start]))
    return out


def test_modes_is_registered_and_builds_from_a_recipe_node():
    fracturer = load_plugins().registry.build("fracturer", {"name": "modes"}, key="data.generate.fracturer")
    assert type(fracturer).__name__ == "ModesFracturer"


def test_pieces_are_watertight_and_share_their_fracture_faces_exactly(broken):
    assert len(broken) == 5
    for i, piece in enumerate(broken):
        assert piece.is_watertight and piece.is_winding_consistent and piece.volume > 0
        label = piece.face_attributes["neighbour"]
        assert (label >= -1).all() and (label != i).all() and (label >= 0).any()
        for j in np.unique(label[label >= 0]):
            mine = Counter(_triangles(piece, np.flatnonzero(label == j)))
            other = broken[j]
            theirs = _triangles(other, np.flatnonzero(other.face_attributes["neighbour"] == i))
            # the same triangles with the same coordinates, in the opposite orientation
            reversed_ = Counter(tuple([t[0], t[2], t[1]]) for t in theirs)
            flipped = Counter()
            for t in reversed_.elements():
                rows = list(t)
                start = rows.index(min(rows))
                flipped[tuple(rows[start:] + rows[:start])] += 1
            assert mine == flipped


def test_volumes_add_up_and_respect_the_volume_constraint(blob, broken):
    volumes = np.array([p.volume for p in broken])
    assert volumes.sum() == pytest.approx(blob.volume, rel=1e-6)
    assert volumes.min() >= (1 / 50) * blob.volume / len(broken) * (1 - 1e-9)
    outer = sum(float(p.area_faces[p.face_attributes["neighbour"] == -1].sum()) for p in broken)
    assert outer == pytest.approx(blob.area, rel=1e-6)  # the outer surface is the object's own


@pytest.mark.parametrize("k", [2, 3, 8])
def test_k_follows_the_settings(fracturer, blob, k):
    pieces = fracturer.fracture(blob, k, seed=k)
    assert len(pieces) == k and all(p.is_watertight for p in pieces)


def test_same_seed_gives_the_same_pieces_and_another_seed_others(fracturer, blob, broken):
    again = _fracturer().fracture(blob, 5, seed=11)  # a fresh instance: no cached modes
    for a, b in zip(broken, again, strict=True):
        assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)
    other = fracturer.fracture(blob, 5, seed=12)
    assert any(len(a.faces) != len(b.faces) or not np.array_equal(a.vertices, b.vertices) for a, b in zip(broken, other, strict=True))


def test_bad_settings_and_inputs_get_one_line_errors(fracturer, blob):
    from sare.errors import SareError

    with pytest.raises(SareError, match="max_pieces"):
        fracturer.fracture(blob, 21, seed=0)
    open_mesh = blob.copy()
    open_mesh.update_faces(np.arange(len(open_mesh.faces) - 1))
    with pytest.raises(SareError, match="not watertight"):
        fracturer.fracture(open_mesh, 3, seed=0)


def test_cli_generates_a_tiny_modes_set(tmp_path):
    out = tmp_path / "data"
    args = ["data", "generate", "--out", str(out), "--objects", "1", "--pieces", "2-4", "--families", "tile", "--fracturer", "modes", "--seed", "2", "--quiet"]
    assert main(args) == 0
    folders = sorted(out.glob("everyday/*/*/fractured_0"))
    assert len(folders) == 1
    for folder in folders:
        pieces = [trimesh.load(p, force="mesh") for p in sorted(folder.glob("piece_*.obj"))]
        assert 2 <= len(pieces) <= 4
        assert all(p.is_watertight for p in pieces)
