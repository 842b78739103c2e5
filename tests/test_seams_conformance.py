"""Conformance of the kinds that need the outside world: every registered reader is built on a
small generated dataset in its layout and reads the generated geometry back exactly, every
launcher runs two trivial jobs, and the example out-of-tree plugin (installed in the test
environment, as ``.ci/run`` does) contributes its encoder to ``test_conformance.py``'s contract.

A reader declares ``TEST_DATA``: the layout of the generated test dataset it reads
(``breaking_bad``, ``rpf_hdf5``, ``garf_hdf5`` or ``folder``); a launcher may declare
``TEST_CONFIG`` (constructor arguments) and ``REQUIRES`` (an optional package)."""

from __future__ import annotations

import functools
import shutil
from pathlib import Path

import numpy as np
import pytest

from sare.data.formats import piece_files, write_garf_hdf5, write_rpf_hdf5
from sare.data.generate import generate_dataset
from sare.data.mesh_io import load_fragment
from sare.data.poses import write_poses
from sare.errors import SareError
from sare.plugins import load_plugins

NAMES = load_plugins().registry  # names only, for parametrising; each test builds from a fresh plugin set


@pytest.fixture(scope="module")
def layouts(tmp_path_factory) -> dict[str, dict[str, str]]:
    """One generated fracture (3 pieces) in every layout: reader node parameters per ``TEST_DATA``."""
    base = tmp_path_factory.mktemp("layouts")
    root = base / "bb"
    generate_dataset(root, objects=1, pieces=(3, 3), fractures=1, seed=2, fracturer={"name": "planar"}, progress=False,
                     registry=load_plugins().registry)
    write_rpf_hdf5(root, base / "rpf.hdf5")
    write_garf_hdf5(root, base / "garf.hdf5")
    (obj,) = (root / "data_split" / "everyday.train.txt").read_text().split()
    folder = shutil.copytree(root / obj / "fractured_0", base / "folder")
    write_poses(folder / "gt_poses.json", {p.name: np.eye(4) for p in piece_files(folder)})
    return {"root": str(root), "fracture": str(root / obj / "fractured_0"), "breaking_bad": {},
            "rpf_hdf5": {"path": str(base / "rpf.hdf5")}, "garf_hdf5": {"path": str(base / "garf.hdf5")}, "folder": {"path": str(folder)}}


@pytest.mark.parametrize("name", NAMES.names("reader"))
def test_reader_contract(name, layouts, registry):
    layout = getattr(registry.get("reader", name).load(), "TEST_DATA", None)
    if layout not in layouts:
        pytest.skip(f"reader '{name}' declares no TEST_DATA layout of the generated test dataset")
    reader = registry.build("reader", {"name": name, **layouts[layout]}, key="data.reader", root=layouts["root"], split="train")
    items = reader.items()
    assert items and all(isinstance(i, str) for i in items) and len(reader) == len(items)
    fs = reader.read(items[0])
    assert fs.name == items[0]
    generated = [load_fragment(p) for p in piece_files(Path(layouts["fracture"]))]
    assert len(fs.fragments) == len(generated) == 3
    for got, want in zip(fs.fragments, generated, strict=True):  # the generated geometry, exactly
        np.testing.assert_array_equal(got.vertices, want.vertices)
        np.testing.assert_array_equal(got.faces, want.faces)
    np.testing.assert_array_equal(fs.poses, np.tile(np.eye(4), (3, 1, 1)))  # pieces stored assembled
    again = reader.read(items[0])
    assert all(np.array_equal(a.vertices, b.vertices) for a, b in zip(fs.fragments, again.fragments, strict=True))
    with pytest.raises(SareError):
        reader.read("no/such/item")


@pytest.mark.parametrize("name", NAMES.names("launcher"))
def test_launcher_contract(name, registry, tmp_path, monkeypatch):
    """Two picklable jobs, results in input order, in worker processes where the launcher uses them."""
    factory = registry.get("launcher", name).load()
    pytest.importorskip(getattr(factory, "REQUIRES", "sare"))
    monkeypatch.chdir(tmp_path)  # a launcher's own files (submitit's pickles and logs) stay in the test's folder
    launcher = registry.build("launcher", {"name": name, **getattr(factory, "TEST_CONFIG", {})}, key="run.launcher", jobs=2)
    assert launcher.jobs == 2
    assert launcher.launch([functools.partial(pow, 2, 3), functools.partial(pow, 3, 2)]) == [8, 9]
    assert launcher.launch([]) == []


def test_example_out_of_tree_plugin_is_installed(registry):
    """``pip install -e plugins/sare-toy-encoder`` (README, .ci/run): its encoder is registered
    through its entry point, so the encoder contract in test_conformance.py runs it."""
    entry = registry.get("encoder", "toy_mlp")
    assert entry.provider == "toy_encoder" and entry.version.startswith("sare-toy-encoder ")
