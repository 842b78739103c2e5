import h5py
import numpy as np
import pytest
import trimesh

from sare.data.formats import shared_faces, write_garf_hdf5, write_rpf_hdf5
from sare.data.generate import generate_dataset
from sare.data.mesh_io import load_fragment, save_mesh
from sare.data.shapes import FAMILIES, make_shape
from sare.errors import SareError
from sare.fragments import Fragment
from sare.interfaces import Reader
from sare.plugins import load_plugins


def reader(name, **params):
    return load_plugins().registry.build("reader", {"name": name, **params}, key="data.reader")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("bb")
    generate_dataset(root, objects=3, pieces=(2, 4), fractures=2, seed=5, progress=False, registry=load_plugins().registry)
    return root


def test_breaking_bad_reader_reads_generated_fractures(dataset):
    bb = reader("breaking_bad", root=str(dataset), split="train")
    val = reader("breaking_bad", root=str(dataset), split="val")
    assert isinstance(bb, Reader)
    assert len(bb) + len(val) == 3 * 2
    item = bb.items()[0]
    assert item.startswith("everyday/") and item.split("/")[-1].startswith("fractured_")
    fs = bb.read(item)
    np.testing.assert_array_equal(fs.poses, np.repeat(np.eye(4)[None], len(fs), axis=0))
    assert [f.name for f in fs.fragments] == [f"piece_{i}" for i in range(len(fs))]
    # object i is drawn from rng([seed, i]): the pieces tile it exactly
    index = int(item.split("/")[2].rsplit("_", 1)[1])
    whole = make_shape(FAMILIES[index % len(FAMILIES)], np.random.default_rng([5, index]))
    volume = sum(trimesh.Trimesh(f.vertices, f.faces, process=False).volume for f in fs.fragments)
    assert volume == pytest.approx(whole.volume, rel=1e-6)


def test_fracturer_to_folder_to_reader_is_bit_exact(tmp_path):
    pieces = load_plugins().registry.build("fracturer", {"name": "voronoi"}, key="f").fracture(
        make_shape("bowl", np.random.default_rng(1)), 3, seed=2
    )
    for i, p in enumerate(pieces):
        save_mesh(p, tmp_path / "everyday/Bowl/b0/fractured_0" / f"piece_{i}.obj")
    (tmp_path / "data_split").mkdir()
    (tmp_path / "data_split/everyday.train.txt").write_text("everyday/Bowl/b0\n")
    fs = reader("breaking_bad", root=str(tmp_path)).read("everyday/Bowl/b0/fractured_0")
    for p, f in zip(pieces, fs.fragments, strict=False):
        np.testing.assert_array_equal(f.vertices, p.vertices)
        np.testing.assert_array_equal(f.faces, p.faces)


def test_hdf5_round_trips_are_exact(dataset, tmp_path):
    bb = reader("breaking_bad", root=str(dataset), split="val")
    assert write_rpf_hdf5(dataset, tmp_path / "everyday.hdf5") == 6
    assert write_garf_hdf5(dataset, tmp_path / "garf.hdf5") == 6
    rpf = reader("rpf_hdf5", path=str(tmp_path / "everyday.hdf5"), split="val")
    garf = reader("garf_hdf5", path=str(tmp_path / "garf.hdf5"), split="val")
    assert rpf.items() == garf.items() == bb.items()
    for item in bb.items():
        ref = {f.name: f for f in bb.read(item).fragments}
        for other in (rpf.read(item), garf.read(item)):
            got = {f.name: f for f in other.fragments}
            assert set(got) == set(ref)
            for name, f in ref.items():
                np.testing.assert_array_equal(got[name].vertices, f.vertices)
                np.testing.assert_array_equal(got[name].faces, f.faces)
        labels = garf.read(item).meta["shared_faces"]
        assert all(((lab >= -1) & (lab < len(labels))).all() and (lab >= 0).any() for lab in labels)


def test_rpf_parts_are_sorted_lexicographically(tmp_path):
    path = tmp_path / "toy.hdf5"
    with h5py.File(path, "w") as h5:
        h5["data_split/toy/train"] = np.array([b"toy/obj/frac"])
        for part in ("2", "10", "1"):
            h5[f"toy/obj/frac/{part}/vertices"] = np.random.default_rng(int(part)).random((5, 3))
    fs = reader("rpf_hdf5", path=str(path)).read("toy/obj/frac")
    assert [f.name for f in fs.fragments] == ["1", "10", "2"]
    assert all(f.faces is None for f in fs.fragments)  # no faces: point clouds


def test_shared_faces_of_two_touching_cubes():
    a = trimesh.creation.box(bounds=[[0, 0, 0], [1, 1, 1]])
    b = trimesh.creation.box(bounds=[[1, 0, 0], [2, 1, 1]])
    la, lb = shared_faces([(a.vertices, a.faces), (b.vertices, b.faces)])
    on_x1_a = np.isclose(a.vertices[a.faces][:, :, 0], 1).all(axis=1)
    on_x1_b = np.isclose(b.vertices[b.faces][:, :, 0], 1).all(axis=1)
    np.testing.assert_array_equal(la, np.where(on_x1_a, 1, -1))
    np.testing.assert_array_equal(lb, np.where(on_x1_b, 0, -1))
    assert on_x1_a.sum() == 2


def test_part_count_filter_skips_with_a_warning(dataset):
    with pytest.warns(UserWarning, match="skipped"):
        bb = reader("breaking_bad", root=str(dataset), split="train", min_parts=4, max_parts=4)
    assert bb.skipped and all(len(bb.read(i)) == 4 for i in bb.items())


def test_missing_split_file_names_the_expected_path(tmp_path):
    with pytest.raises(SareError, match=r"data_split/everyday\.train\.txt") as err:
        reader("breaking_bad", root=str(tmp_path))
    assert "\n" not in str(err.value)


@pytest.mark.parametrize("kind", ["garbage", "no_split", "missing_item"])
def test_bad_hdf5_is_one_line(tmp_path, kind):
    path = tmp_path / "bad.hdf5"
    if kind == "garbage":
        path.write_bytes(b"not an hdf5 file at all")
        expected = "cannot open"
    else:
        with h5py.File(path, "w") as h5:
            if kind == "no_split":
                h5["other/x"] = np.zeros(3)
                expected = "missing group 'data_split'"
            else:
                h5["data_split/bad/train"] = np.array([b"bad/obj/frac"])
                expected = "missing group 'bad/obj/frac"
    for name in ("rpf_hdf5", "garf_hdf5"):
        with pytest.raises(SareError, match=expected) as err:
            reader(name, path=str(path), **({"category": "bad"} if name == "garf_hdf5" else {}))
        assert "\n" not in str(err.value) and "bad.hdf5" in str(err.value)


def test_folder_reader_meshes_and_point_clouds(tmp_path):
    pts = np.random.default_rng(0).random((50, 3))
    save_mesh(Fragment("a", pts, None, pts / np.linalg.norm(pts, axis=1, keepdims=True)), tmp_path / "a.ply")
    save_mesh(trimesh.creation.box(), tmp_path / "b.stl")
    fs = reader("folder", path=str(tmp_path)).read(tmp_path.name)
    assert [f.name for f in fs.fragments] == ["a", "b"] and fs.poses is None
    assert fs.fragments[0].faces is None and fs.fragments[0].normals.shape == (50, 3)
    assert fs.fragments[1].is_mesh


@pytest.mark.parametrize(
    "content, message",
    [(None, "no such file"), (b"", "empty|cannot read"), (b"v nan 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "NaN"),
     (b"v 0 0 0\nv 0 0 0\nv 0 0 0\nf 1 2 3\n", "degenerate")],
)
def test_mesh_io_errors_are_one_line(tmp_path, content, message):
    path = tmp_path / "x.obj"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(SareError, match=message) as err:
        load_fragment(path)
    assert "\n" not in str(err.value)
