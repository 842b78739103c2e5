"""Issue 15, one test (or a few) per item: ASCII PLY, concurrent writers and stale temporaries,
data settings stored with the data, scramble --out, value ranges, one-line errors, failed
generate runs, checkpoint recovery between renames, and permissions under the umask.
(The CLI table of bad inputs is tests/test_bad_inputs.py; two concurrent runs, test_concurrency.py.)"""

from __future__ import annotations

import json
import os
import stat
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import save_file

from sare import stages
from sare.atomic import atomic_write_text
from sare.cli.main import main
from sare.config import load_recipe
from sare.data.generate import generate_dataset
from sare.data.mesh_io import load_fragment, save_mesh
from sare.data.poses import read_poses, write_poses
from sare.data.scramble import scramble_fracture
from sare.errors import ConfigError, SareError
from sare.fragments import Fragment
from sare.model.checkpoint import read_weights, save_weights
from sare.plugins import load_plugins
from sare.settings import TrainSettings
from sare.sweep_points import expand
from sare.train.checkpoint import save_training
from sare.train.trainer import Trainer

ROOT = Path(__file__).resolve().parents[1]
QUICKSTART = ROOT / "recipes" / "quickstart.yaml"
TINY = [
    "model.encoder={name: shapevae, width: 32, heads: 2, num_layers: 1, embed_dim: 16, num_freqs: 4, frozen: false, checkpoint: null}",
    "model.backbone={name: dit, width: 32, num_layers: 2, heads: 2, ff_mult: 2, time_dim: 32, fourier_freqs: 4}",
    "model.head_layer=1",
    "data.queries=48",
    "data.allocator={name: area, min_per_part: 8}",
    "data.generate={objects: 4, pieces: 2-3, fractures: 1, seed: 0, subset: everyday, fracturer: {name: planar}}",
    "train.max_steps=6",
    "train.batch_size=2",
    "train.log_every=1",
    "train.checkpoint_every=3",
    "run.threads=1",
    "model.surface_head={name: descriptor_mlp, points: 300, steps: 30}",
]
GEN = ["--objects", "3", "--pieces", "2-3", "--fractures", "1", "--fracturer", "planar", "--quiet"]


def one_line(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err and len(err.splitlines()) == 1, err
    return err


def tiny(root: Path, *extra: str):
    return load_recipe(QUICKSTART, [*TINY, f"data.root={root}", *extra])


def split_names(root: Path) -> list[str]:
    return sorted((root / "data_split/everyday.train.txt").read_text().split() + (root / "data_split/everyday.val.txt").read_text().split())


@pytest.fixture(scope="module")
def data_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("hardening") / "ds"
    stages.data_stage(tiny(root), load_plugins().registry)
    return root


# -- 1. ASCII PLY point clouds --------------------------------------------------------------
def ascii_ply(path: Path, points: np.ndarray, normals: np.ndarray | None = None) -> Path:
    props = ["x", "y", "z"] + (["nx", "ny", "nz"] if normals is not None else [])
    rows = points if normals is None else np.hstack([points, normals])
    header = ["ply", "format ascii 1.0", f"element vertex {len(points)}", *(f"property float {p}" for p in props), "end_header"]
    path.write_text("\n".join(header) + "\n" + "".join(" ".join(f"{v:g}" for v in r) + "\n" for r in rows))
    return path


def test_ascii_and_binary_ply_clouds_load_with_and_without_normals(tmp_path):
    points = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=float)
    normals = np.array([[0, 0, 1], [1, 0, 0], [0, 1, 0], [0, 0, -1]], dtype=float)
    plain = load_fragment(ascii_ply(tmp_path / "a.ply", points))
    with_n = load_fragment(ascii_ply(tmp_path / "an.ply", points, normals))
    binary = load_fragment(save_mesh(Fragment("b", points, None, normals), tmp_path / "bn.ply"))
    assert np.array_equal(plain.vertices, points) and plain.normals is None
    assert np.array_equal(with_n.normals, normals) and np.array_equal(binary.normals, normals)
    assert np.array_equal(load_fragment(save_mesh(Fragment("b", points, None), tmp_path / "b.ply")).vertices, points)


def test_scramble_reads_ascii_ply_pieces(tmp_path):
    rng = np.random.default_rng(0)
    src = tmp_path / "fractured_0"
    src.mkdir()
    clouds = [rng.random((30, 3)) + i for i in range(2)]
    for i, c in enumerate(clouds):
        ascii_ply(src / f"piece_{i}.ply", c, np.tile([0.0, 0.0, 1.0], (30, 1)))
    poses = scramble_fracture(src, tmp_path / "out", seed=0)
    for i, c in enumerate(clouds):
        moved = load_fragment(tmp_path / "out" / f"piece_{i}.ply").vertices  # .ply: the clouds' normals travel with them
        T = poses[f"piece_{i}.ply"]
        back = moved @ T[:3, :3].T + T[:3, 3]
        assert np.allclose(back[np.lexsort(back.T)], c[np.lexsort(c.T)], atol=1e-6)  # vertex order is shuffled


# -- 2. concurrent writers: locks, stale temporaries ----------------------------------------
def test_a_held_lock_makes_the_second_process_wait_and_say_who_holds_it(tmp_path, capsys):
    from sare.locking import hold, lock_path

    folder = tmp_path / "root"
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time\nfrom sare.locking import hold\n"
         f"with hold({str(folder)!r}):\n    print('held', flush=True)\n    time.sleep(1)\n    open({str(tmp_path / 'released')!r}, 'w').close()\n"],
        stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline().strip() == "held"
    with hold(folder, "data root"):
        assert (tmp_path / "released").exists(), "acquired while the other process still held the lock"
    holder.wait()
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and f"pid {holder.pid} on" in err and str(folder) in err, err
    assert lock_path(folder).parent == tmp_path


def test_a_second_training_of_one_train_key_waits_and_reuses_the_first(data_root, tmp_path, monkeypatch):
    run_dir = tmp_path / "_train" / "key"
    script = (  # another run holding the training's lock, finishing it while this one waits
        "import time\nfrom pathlib import Path\nfrom sare.locking import hold\n"
        f"d = Path({str(run_dir)!r})\n"
        "with hold(d, 'training'):\n    print('held', flush=True)\n    time.sleep(1)\n"
        "    d.mkdir(parents=True)\n    (d / 'model.safetensors').write_text('w')\n    (d / 'train_done.json').write_text('{}')\n")
    holder = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline().strip() == "held"
    monkeypatch.setattr(Trainer, "run", lambda *a, **k: pytest.fail("trained a second time"))
    assert stages.train_stage(tiny(data_root), run_dir, load_plugins(), progress=False) == run_dir / "model.safetensors"
    assert holder.wait() == 0


def test_generate_removes_stale_temporaries_of_finished_fractures(tmp_path, capsys):
    out = tmp_path / "ds"
    assert main(["data", "generate", "--out", str(out), *GEN]) == 0
    obj = out / split_names(out)[0]
    stale = [obj / ".fractured_0.tmp4242", out / ".meta.json.tmp4242", out / "data_split" / ".everyday.val.txt.tmp4242"]
    stale[0].mkdir()
    (stale[0] / "piece_0.obj").write_text("v 0 0 0\n")
    for f in stale[1:]:
        f.write_text("partial")
    assert main(["data", "generate", "--out", str(out), *GEN]) == 0
    assert "3 already present" in capsys.readouterr().out
    assert not any(f.exists() for f in stale)


# -- 3. generation settings are stored with the data and checked ----------------------------
def test_data_stage_extends_or_refuses_a_root_generated_with_other_settings(tmp_path):
    root = tmp_path / "ds"
    stages.data_stage(tiny(root, "data.generate.objects=3"), load_plugins().registry)
    assert len(split_names(root)) == 3
    stages.data_stage(tiny(root, "data.generate.objects=5"), load_plugins().registry)  # more objects extend the root
    assert len(split_names(root)) == 5 and json.loads((root / "meta.json").read_text())["objects"] == 5
    with pytest.raises(SareError, match=r"other settings than data.generate \(seed=0, now 1\); set data.generate to them"):
        stages.data_stage(tiny(root, "data.generate.objects=5", "data.generate.seed=1"), load_plugins().registry)
    stages.data_stage(tiny(root, "data.generate.objects=5", "data.generate.fractures=2"), load_plugins().registry)
    with pytest.raises(SareError, match=r"fractures=2, now 1"):  # the readers would still see fractured_1
        stages.data_stage(tiny(root, "data.generate.objects=5"), load_plugins().registry)


def test_data_stage_uses_a_foreign_dataset_as_it_is(tmp_path):
    root = tmp_path / "bb"
    (root / "data_split").mkdir(parents=True)
    (root / "data_split" / "everyday.train.txt").write_text("")
    assert stages.data_stage(tiny(root), load_plugins().registry) == root
    assert sorted(p.name for p in root.iterdir()) == ["data_split"]


# -- 4. scramble --out ------------------------------------------------------------------------
def test_scramble_refuses_a_non_empty_out_or_the_source_and_force_replaces(data_root, tmp_path):
    src = data_root / split_names(data_root)[0] / "fractured_0"
    before = {p.name: p.read_bytes() for p in src.iterdir()}
    out = tmp_path / "inst"
    scramble_fracture(src, out, seed=0)
    (out / "piece_9.obj").write_text("v 0 0 0\n")  # a piece of an earlier, larger instance
    with pytest.raises(SareError, match="is not empty"):
        scramble_fracture(src, out, seed=1)
    scramble_fracture(src, out, seed=1, force=True)
    assert sorted(p.name for p in out.iterdir()) == sorted([*before, "gt_poses.json"])
    for target in (src, src / "sub", src.parent):
        with pytest.raises(SareError, match="overlaps the source"):
            scramble_fracture(src, target, seed=0, force=True)
    assert {p.name: p.read_bytes() for p in src.iterdir()} == before


# -- 5. value ranges in the schema -----------------------------------------------------------
@pytest.mark.parametrize("override, key", [
    ("train.max_steps=-5", "train.max_steps"), ("train.batch_size=0", "train.batch_size"),
    ("train.checkpoint_every=0", "train.checkpoint_every"), ("train.log_every=0", "train.log_every"),
    ("data.queries=0", "data.queries"), ("run.name=../..", "run.name"), ("data.generate.subset=..", "data.generate.subset"),
    ("data.generate.seed=-1", "data.generate.seed"), ("train.lr=.nan", "train.lr"), ("eval.samples=0", "eval.samples"),
])
def test_out_of_range_recipe_values_name_their_key(override, key):
    with pytest.raises(ConfigError, match=f"'{key}' must be"):
        load_recipe(QUICKSTART, [override])


def test_sweep_points_and_python_settings_are_range_checked_too():
    with pytest.raises(ConfigError, match="sweep point batch_size=0: 'train.batch_size' must be >= 1, got 0"):
        expand(load_recipe(QUICKSTART), ["train.batch_size=4,0"])
    with pytest.raises(ConfigError, match="'train.max_steps' must be >= 1"):
        TrainSettings(max_steps=-5)


def test_nan_component_parameters_are_refused_with_the_key(registry, capsys):
    with pytest.raises(ConfigError, match="'data.generate.fracturer.roughness': NaN is not a number"):
        registry.build("fracturer", {"name": "voronoi", "roughness": float("nan")}, key="data.generate.fracturer")
    assert main(["run", str(QUICKSTART), "data.generate.fracturer={name: voronoi, roughness: .nan}", "--dry-run"]) == 2
    assert "data.generate.fracturer.roughness" in one_line(capsys)


def test_a_nonsense_max_steps_never_marks_a_checkpoint_finished(data_root, tmp_path, capsys):
    assert main(["run", str(QUICKSTART), *TINY, f"data.root={data_root}", f"run.out={tmp_path}", "train.max_steps=-5"]) == 2
    assert "'train.max_steps' must be >= 1, got -5" in one_line(capsys)
    assert not list(tmp_path.iterdir())


# -- 6. errors that were tracebacks ----------------------------------------------------------
def test_an_unwritable_out_is_one_line_before_any_work(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr("sare.paths.os.access", lambda path, mode: False)  # as a non-root user without write access sees it
    assert main(["data", "generate", "--out", str(tmp_path / "new" / "ds"), *GEN]) == 2
    assert f"--out {tmp_path / 'new' / 'ds'}: {tmp_path} is not writable" in one_line(capsys)
    assert not list(tmp_path.iterdir())


def test_checkpoint_metadata_malformed_or_incomplete_is_one_line(tmp_path):
    path = tmp_path / "model.safetensors"
    for meta, message in (("{not json", "not valid JSON"), ("[1]", "must be a JSON object"),
                          (json.dumps({"model": {}, "sampler": {}}), "lacks data, model.encoder, model.backbone, model.heads, model.head_layer, model.max_parts, model.fourier_freqs")):
        save_file({"w": torch.zeros(1)}, str(path), metadata={"sare.model": meta})
        with pytest.raises(SareError, match=message):
            read_weights(path)


def test_garbage_obj_is_not_reported_as_a_missing_module(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "charset_normalizer", None)  # as on an install without it
    path = tmp_path / "junk.obj"
    path.write_bytes(bytes(range(256)) * 8)
    with pytest.raises(SareError, match=r"junk.obj has no vertices \(empty, or not a valid .obj file\)"):
        load_fragment(path)
    path.write_bytes(b"v 0 0 0\nv 1 0 0\nv 0 1 0\n# caf\xe9 (latin-1 comment)\nf 1 2 3\n")
    assert load_fragment(path).faces.tolist() == [[0, 1, 2]]


def test_degeneracy_is_relative_to_the_units(tmp_path, registry):
    from conftest import fractured

    frag = fractured(registry, "box", 2, 0).fragments[0]
    tiny_frag = load_fragment(save_mesh(Fragment("t", frag.vertices * 1e-10, frag.faces), tmp_path / "t.obj"))
    assert np.array_equal(tiny_frag.vertices, frag.vertices * 1e-10)
    far = Fragment("f", frag.vertices * 1e-10 + 1e3, frag.faces)  # below float precision at that offset
    with pytest.raises(SareError, match="all points coincide"):
        load_fragment(save_mesh(far, tmp_path / "f.obj"))
    (tmp_path / "flat.obj").write_text("v 0 0 0\nv 1e-10 0 0\nv 2e-10 0 0\nf 1 2 3\n")
    with pytest.raises(SareError, match="zero surface area"):
        load_fragment(tmp_path / "flat.obj")


def test_empty_pose_list_is_refused(tmp_path):
    (tmp_path / "gt_poses.json").write_text('{"fragments": []}')
    with pytest.raises(SareError, match="'fragments' list is empty"):
        read_poses(tmp_path / "gt_poses.json")


# -- 7. a failed generate run does not block the corrected rerun -----------------------------
def test_failed_generate_leaves_a_root_the_corrected_rerun_can_take(tmp_path, monkeypatch, capsys):
    out = tmp_path / "ds"
    assert main(["data", "generate", "--out", str(out), *GEN, "--seed", "-1"]) == 2
    assert "--seed: must be >= 0, got -1" in one_line(capsys) and not out.exists()
    assert main(["data", "generate", "--out", str(out), *GEN, "--seed", "0"]) == 0

    other = tmp_path / "ds2"
    with monkeypatch.context() as patch:  # the fracturer fails after meta.json is written
        patch.setattr("sare.data.generate._fracture", lambda *a, **k: (_ for _ in ()).throw(SareError("cannot fracture")))
        with pytest.raises(SareError, match="cannot fracture"):
            generate_dataset(other, objects=2, pieces=(2, 3), fractures=1, seed=5, fracturer={"name": "planar"}, progress=False, registry=load_plugins().registry)
    assert not other.exists()  # nothing that looks like data (issue 39 item 7)
    generate_dataset(other, objects=2, pieces=(2, 3), fractures=1, seed=6, fracturer={"name": "planar"}, progress=False, registry=load_plugins().registry)
    assert json.loads((other / "meta.json").read_text())["seed"] == 6 and len(split_names(other)) == 2


# -- 8. a kill between save_training's two renames -------------------------------------------
def test_training_resumes_from_the_old_checkpoint_after_a_kill_between_renames(data_root, tmp_path, monkeypatch):
    real = Trainer.train_step
    run_dir = tmp_path / "train"

    def crash_at_4(self, step):
        if step == 4:
            raise KeyboardInterrupt
        return real(self, step)

    monkeypatch.setattr(Trainer, "train_step", crash_at_4)
    with pytest.raises(KeyboardInterrupt):
        stages.train_stage(tiny(data_root), run_dir, load_plugins(), progress=False)
    os.replace(run_dir / "checkpoint", run_dir / ".checkpoint.old")  # what the kill left: only the old name
    (run_dir / ".model.safetensors.x1y2.tmp").write_bytes(b"torn")
    steps: list[int] = []

    def record(self, step):
        steps.append(step)
        return real(self, step)

    monkeypatch.setattr(Trainer, "train_step", record)
    stages.train_stage(tiny(data_root), run_dir, load_plugins(), progress=False)
    assert steps == [3, 4, 5], "progress up to the step-3 checkpoint must survive"
    assert not (run_dir / ".checkpoint.old").exists() and not list(run_dir.glob(".*.tmp"))


def test_save_training_after_a_kill_past_the_second_rename(tmp_path):
    model = torch.nn.Linear(2, 2)
    opt = torch.optim.AdamW(model.parameters())
    directory = tmp_path / "checkpoint"
    save_training(directory, model, opt, {"step": 1}, {})
    (tmp_path / ".checkpoint.old").mkdir()  # the previous checkpoint, not yet removed
    (tmp_path / ".checkpoint.old" / "state.json").write_text("{}")
    save_training(directory, model, opt, {"step": 2}, {})
    assert json.loads((directory / "state.json").read_text())["step"] == 2 and not (tmp_path / ".checkpoint.old").exists()


# -- 9. permissions follow the umask ---------------------------------------------------------
def test_written_results_honour_the_umask(tmp_path):
    old = os.umask(0o022)
    try:
        model = torch.nn.Linear(2, 2)
        save_weights(tmp_path / "model.safetensors", model, {})
        atomic_write_text(tmp_path / "summary.json", "{}")
        write_poses(tmp_path / "poses.json", {"a": np.eye(4)})
        save_training(tmp_path / "checkpoint", model, torch.optim.AdamW(model.parameters()), {"step": 1}, {})
    finally:
        os.umask(old)
    for name in ("model.safetensors", "summary.json", "poses.json", "checkpoint/model.safetensors", "checkpoint/optimizer.safetensors",
                 "checkpoint/state.json"):
        assert stat.S_IMODE((tmp_path / name).stat().st_mode) == 0o644, name
    assert stat.S_IMODE((tmp_path / "checkpoint").stat().st_mode) == 0o755
