import json

import numpy as np
import pytest

from sare.cli.main import main
from sare.data.mesh_io import load_fragment
from sare.plugins import load_plugins


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    out = tmp_path_factory.mktemp("gen") / "data"
    args = ["data", "generate", "--out", str(out), "--objects", "4", "--pieces", "2-3", "--fractures", "1"]
    assert main([*args, "--seed", "3", "--format", "hdf5", "--quiet"]) == 0
    return out, args


def test_generate_writes_breaking_bad_layout_and_hdf5(generated):
    out, _ = generated
    train = (out / "data_split/everyday.train.txt").read_text().split()
    val = (out / "data_split/everyday.val.txt").read_text().split()
    assert len(train) + len(val) == 4 and not set(train) & set(val) and len(val) == 1
    for obj in train + val:
        category = obj.split("/")[1]
        assert category[0].isupper()
        pieces = sorted((out / obj / "fractured_0").glob("piece_*.obj"))
        assert 2 <= len(pieces) <= 3
    meta = json.loads((out / "meta.json").read_text())
    assert meta["pieces"] == [2, 3] and meta["seed"] == 3 and meta["fracturer"] == {"name": "voronoi"}
    assert (out / "everyday.hdf5").is_file()


def test_generate_resumes_and_cleans_interrupted_folders(generated, capsys):
    out, args = generated
    obj = (out / "data_split/everyday.train.txt").read_text().split()[0]
    kept = out / obj / "fractured_0" / "piece_0.obj"
    stamp = kept.stat().st_mtime_ns
    stale = out / obj / ".fractured_1.tmp999"  # what a killed run leaves behind
    stale.mkdir()
    (stale / "piece_0.obj").write_text("v 0 0 0\n")
    assert main([*args[:-1], "2", "--seed", "3", "--quiet"]) == 0
    assert "4 fractures written, 4 already present" in capsys.readouterr().out
    assert kept.stat().st_mtime_ns == stamp and not stale.exists()
    assert len(list((out / obj / "fractured_1").glob("piece_*.obj"))) >= 2


def test_generate_with_other_settings_refuses_to_mix(generated, capsys):
    out, args = generated
    assert main([*args, "--seed", "4", "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert "seed=3" in err and "\n" not in err


def rows(points: np.ndarray) -> np.ndarray:
    """Points in a canonical order (rounded lexicographic), to compare clouds whose order differs."""
    return points[np.lexsort(np.round(points, 6).T[::-1])]


def test_scramble_poses_map_pieces_back(generated, tmp_path):
    out, _ = generated
    obj = (out / "data_split/everyday.train.txt").read_text().split()[0]
    src = out / obj / "fractured_0"
    assert main(["data", "scramble", str(src), "--out", str(tmp_path), "--seed", "1"]) == 0
    gt = json.loads((tmp_path / "gt_poses.json").read_text())["fragments"]
    originals = sorted(src.glob("piece_*.obj"), key=lambda p: int(p.stem.split("_")[1]))
    assert [g["name"] for g in gt] == [f"piece_{i}.obj" for i in range(len(originals))]
    for entry, orig in zip(gt, originals, strict=False):
        T = np.asarray(entry["transform"])
        moved = load_fragment(tmp_path / entry["name"]).vertices
        assert np.linalg.norm(T[:3, :3] - np.eye(3)) > 1e-3  # really rotated
        back = moved @ T[:3, :3].T + T[:3, 3]
        np.testing.assert_allclose(rows(back), rows(load_fragment(orig).vertices), atol=1e-6)  # vertex order is shuffled
    fs = load_plugins().registry.build("reader", {"name": "folder", "path": str(tmp_path)}, key="r").read(tmp_path.name)
    np.testing.assert_allclose(fs.poses[0], np.asarray(gt[0]["transform"]))


def test_scramble_without_rotation_only_moves_pieces(generated, tmp_path):
    out, _ = generated
    src = out / (out / "data_split/everyday.train.txt").read_text().split()[0] / "fractured_0"
    assert main(["data", "scramble", str(src), "--out", str(tmp_path), "--seed", "1", "--no-rotation"]) == 0
    for entry in json.loads((tmp_path / "gt_poses.json").read_text())["fragments"]:
        T = np.asarray(entry["transform"])
        np.testing.assert_allclose(T[:3, :3], np.eye(3))
        original = load_fragment(src / entry["name"]).vertices
        np.testing.assert_allclose(rows(load_fragment(tmp_path / entry["name"]).vertices + T[:3, 3]), rows(original), atol=1e-6)


@pytest.mark.parametrize("layout", ["rpf", "garf"])
def test_convert(generated, tmp_path, layout, capsys):
    out, _ = generated
    target = tmp_path / f"x_{layout}.hdf5"
    assert main(["data", "convert", str(out), "--out", str(target), "--layout", layout]) == 0
    assert target.is_file() and f"({layout} layout)" in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv, message",
    [
        (["data", "generate", "--out", "{tmp}/g", "--objects", "2", "--pieces", "1-3"], "2 <= A <= B"),
        (["data", "generate", "--out", "{tmp}/g", "--objects", "2", "--fracturer", "voronio"], "Did you mean 'voronoi'"),
        (["data", "scramble", "{tmp}/missing", "--out", "{tmp}/s"], "no piece files"),
        (["data", "convert", "{tmp}/missing", "--out", "{tmp}/x.hdf5"], "not found"),
    ],
)
def test_bad_input_is_one_line(tmp_path, capsys, argv, message):
    assert main([a.format(tmp=tmp_path) for a in argv]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "\n" not in err
