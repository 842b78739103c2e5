"""``sare data generate --mesh``: user meshes repaired, normalised, fractured, split by object."""

import json

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from sare.cli.main import main
from sare.data.mesh_source import MeshRefused, find_meshes, prepare_mesh
from sare.data.shapes import make_shape


def holed_sphere() -> trimesh.Trimesh:
    sphere = trimesh.creation.icosphere(subdivisions=3)
    keep = sphere.triangles_center[:, 2] < 0.9  # one round hole at the top
    return trimesh.Trimesh(sphere.vertices, sphere.faces[keep], process=False)


@pytest.fixture(scope="module")
def mesh_folder(tmp_path_factory):
    root = tmp_path_factory.mktemp("meshes")
    (root / "Rock").mkdir()
    (root / "Ball").mkdir()
    make_shape("blob", np.random.default_rng(5)).export(root / "Rock" / "pebble.ply")
    mesh = holed_sphere()
    mesh.vertices *= [1.0, 0.7, 0.5]
    mesh.export(root / "Ball" / "holed.obj")
    (root / "Ball" / "notes.txt").write_text("not a mesh\n")
    return root


@pytest.fixture(scope="module")
def generated(mesh_folder, tmp_path_factory):
    out = tmp_path_factory.mktemp("gen") / "data"
    return out, ["data", "generate", "--out", str(out), "--mesh", str(mesh_folder), "--pieces", "3-4", "--quiet"]


def on_surface(points: np.ndarray, mesh: trimesh.Trimesh, tol: float = 1e-9, k: int = 64) -> np.ndarray:
    """Whether each point lies on ``mesh`` (exact point-triangle distance to its k nearest faces)."""
    tree = cKDTree(mesh.triangles_center)
    _, idx = tree.query(points, k=min(k, len(mesh.faces)))
    tris = mesh.triangles[idx.ravel()]
    closest = trimesh.triangles.closest_point(tris, np.repeat(points, idx.shape[1], axis=0))
    dist = np.linalg.norm(closest - np.repeat(points, idx.shape[1], axis=0), axis=1).reshape(idx.shape)
    return dist.min(axis=1) < tol


def test_watertight_and_holed_meshes_are_fractured_and_a_text_file_is_refused(generated, capsys):
    out, args = generated
    assert main(args) == 0
    printed = capsys.readouterr().out.splitlines()
    refused = [line for line in printed if line.startswith("refused")]
    assert len(refused) == 1 and "notes.txt: not a mesh file" in refused[0]
    repaired = [line for line in printed if line.startswith("repaired")]
    assert len(repaired) == 1 and repaired[0].endswith("holed.obj: closed 1 holes")
    objects = sorted((out / "data_split/everyday.train.txt").read_text().split() + (out / "data_split/everyday.val.txt").read_text().split())
    assert objects == ["everyday/Ball/holed", "everyday/Rock/pebble"]  # category = folder name
    meta = json.loads((out / "meta.json").read_text())
    assert meta["meshes"] == [str(args[5])] and meta["pieces"] == [3, 4]


@pytest.mark.parametrize("name", ["everyday/Rock/pebble", "everyday/Ball/holed"])
def test_pieces_are_watertight_tile_the_saved_original_and_mate(generated, name):
    out, _ = generated
    original = trimesh.load(out / name / "original.obj", process=False)
    assert original.is_watertight and original.volume > 0
    lo, hi = original.bounds
    assert np.max(hi - lo) == pytest.approx(1.0) and np.allclose((lo + hi) / 2, 0.0, atol=1e-12)
    pieces = [trimesh.load(p, process=False) for p in sorted((out / name / "fractured_0").glob("piece_*.obj"))]
    assert 3 <= len(pieces) <= 4
    assert all(p.is_watertight and p.volume > 0 for p in pieces)
    assert sum(p.volume for p in pieces) == pytest.approx(original.volume, rel=1e-6)
    outer = [on_surface(p.triangles_center, original) for p in pieces]
    assert sum(p.area_faces[o].sum() for p, o in zip(pieces, outer)) == pytest.approx(original.area, rel=1e-6)
    shared = np.zeros((len(pieces), len(pieces)))  # area of piece i's fracture faces lying on piece j
    for i, (p, o) in enumerate(zip(pieces, outer)):
        inner = ~o
        assert inner.any()
        for j, q in enumerate(pieces):
            if j != i:
                hit = on_surface(p.triangles_center[inner], q)
                shared[i, j] = p.area_faces[inner][hit].sum()
                inner[np.flatnonzero(inner)[hit]] = False
        assert not inner.any()  # every fracture face lies on a neighbour
    np.testing.assert_allclose(shared, shared.T, rtol=1e-6, atol=1e-12)  # the mating surfaces coincide


def test_the_holed_mesh_was_repaired_and_the_watertight_one_left_alone(mesh_folder):
    holed = prepare_mesh(mesh_folder / "Ball" / "holed.obj")
    assert holed.repairs == ("closed 1 holes",) and holed.mesh.is_watertight
    assert prepare_mesh(mesh_folder / "Rock" / "pebble.ply").repairs == ()


def test_rerun_resumes_and_a_val_fraction_of_one_holds_everything_out(generated, mesh_folder, tmp_path, capsys):
    out, args = generated
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert "0 fractures written, 2 already present" in printed
    assert "holed.obj: closed 1 holes" in printed  # repairs are reported from original.json on a rerun
    assert json.loads((out / "everyday/Ball/holed/original.json").read_text())["repairs"] == ["closed 1 holes"]
    held = tmp_path / "held"
    assert main(["data", "generate", "--out", str(held), "--mesh", str(mesh_folder / "Ball"), "--val-fraction", "1", "--quiet"]) == 0
    assert (held / "data_split/everyday.train.txt").read_text() == ""
    assert (held / "data_split/everyday.val.txt").read_text().split() == ["everyday/Ball/holed"]


@pytest.mark.parametrize(
    "content, message",
    [
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\n", "no triangles"),
        ("ply\nformat ascii 1.0\nelement vertex 1\nend_header\ngarbage\n", "cannot read it"),
    ],
)
def test_unusable_files_get_one_line_reasons(tmp_path, content, message):
    path = tmp_path / ("bad.obj" if content.startswith("v") else "bad.ply")
    path.write_text(content)
    with pytest.raises(MeshRefused, match=message) as err:
        prepare_mesh(path)
    assert "\n" not in str(err.value) and str(path) in str(err.value)


def test_a_pinched_vertex_between_two_holes_is_split_then_capped(tmp_path):
    sphere = trimesh.creation.icosphere(subdivisions=2)
    fan = np.flatnonzero((sphere.faces == 0).any(axis=1))  # the faces around vertex 0
    ring = sphere.faces[fan]
    first = fan[0]
    # a fan face sharing no edge with the first one: the two holes meet only at vertex 0
    other = next(f for f, tri in zip(fan[1:], ring[1:]) if len(set(tri) & set(sphere.faces[first])) == 1)
    keep = np.setdiff1d(np.arange(len(sphere.faces)), [first, other])
    trimesh.Trimesh(sphere.vertices, sphere.faces[keep], process=False).export(tmp_path / "pinched.obj")
    prepared = prepare_mesh(tmp_path / "pinched.obj")
    # split in two, vertex 0 joins the two triangular holes into one six-edge loop
    assert prepared.repairs == ("split 1 pinched vertices", "closed 1 holes")
    assert prepared.mesh.is_watertight and prepared.mesh.volume > 0


def test_an_open_surface_is_refused_not_capped(tmp_path):
    sheet = trimesh.creation.box((1.0, 1.0, 0.2))
    top = sheet.triangles_center[:, 2] > 0.05
    trimesh.Trimesh(sheet.vertices, sheet.faces[top], process=False).export(tmp_path / "sheet.obj")  # a lone square
    with pytest.raises(MeshRefused, match="open surface"):
        prepare_mesh(tmp_path / "sheet.obj")


def test_neither_or_both_sources_is_a_one_line_error(tmp_path, mesh_folder, capsys):
    assert main(["data", "generate", "--out", str(tmp_path / "x")]) == 2
    assert main(["data", "generate", "--out", str(tmp_path / "x"), "--objects", "2", "--mesh", str(mesh_folder)]) == 2
    assert main(["data", "generate", "--out", str(tmp_path / "x"), "--mesh", str(tmp_path / "missing")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and "either --objects" in err[0] and "no such file" in err[2]


@pytest.mark.parametrize("suffix", [".obj", ".ply", ".stl", ".glb"])
def test_every_mesh_format_gives_the_same_normalised_solid(tmp_path, suffix):
    box = trimesh.creation.box((2.0, 1.0, 0.5))
    box.export(tmp_path / f"box{suffix}")  # STL: a triangle soup, merged on load
    mesh = prepare_mesh(tmp_path / f"box{suffix}").mesh
    assert mesh.is_watertight and mesh.volume == pytest.approx(0.5 * 0.25, rel=1e-6)  # 1 x 0.5 x 0.25 after normalising


def test_names_are_unique_within_a_category(tmp_path):
    for suffix in (".obj", ".stl"):
        trimesh.creation.box().export(tmp_path / f"cube{suffix}")
    found, refused = find_meshes([tmp_path])
    assert [(s.category, s.name) for s in found] == [(tmp_path.name, "cube"), (tmp_path.name, "cube_2")] and refused == []


def test_transfer_recipe_trains_four_variants_and_evaluates_each_on_the_real_set_and_its_own():
    from sare.config import RECIPES_DIR, load_recipe
    from sare.sweep_points import expand

    points = expand(load_recipe(RECIPES_DIR / "transfer.yaml"))
    roots = {(str(p.recipe.data.root), p.recipe.eval.root) for p in points}
    trained = sorted({r for r, _ in roots})
    assert trained == [f"data/transfer/{f}_{s}" for f in ("rough", "voronoi") for s in ("all", "classic")]
    assert roots == {(r, e) for r in trained for e in ("data/transfer_real", None)}
    rough_all = next(p.recipe for p in points if str(p.recipe.data.root) == "data/transfer/rough_all")
    assert rough_all.data.generate.shapes.stretch == 0.3 and rough_all.data.generate.shapes.random_up
    assert rough_all.data.part_rotation  # the quickstart's rotated task


def test_eval_root_points_the_evaluation_at_another_dataset(generated):
    from sare.config import RECIPES_DIR, load_recipe
    from sare.plugins import load_plugins
    from sare.stages import make_dataset

    out, args = generated
    main(args)
    recipe = load_recipe(RECIPES_DIR / "quickstart.yaml", ["data.root=/nonexistent", "data.reader.max_parts=4"])
    dataset = make_dataset(recipe, load_plugins().registry, "train", train=False, root=str(out))
    assert len(dataset) >= 1  # read from the --mesh dataset, not data.root
