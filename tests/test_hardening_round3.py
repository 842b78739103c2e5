"""Issue 39 (hardening, round 3), one parametrised test (or a few) per finding: non-UTF-8 names and
bytes, ``assemble --out`` collisions, workers that outlive a killed parent, concurrent
evaluations of one point, crafted checkpoint sizes, unbounded or unchecked values, failed
``data generate`` runs, environment secrets in recipes, writes outside the output folder,
progress without a terminal, and traces a scrambled instance must not leave.
(The CLI table of bad inputs, grown by the same cases, is tests/test_bad_inputs.py.)"""

from __future__ import annotations

import io
import json
import os
import re
import signal
import subprocess
import sys
import textwrap
import time
from contextlib import contextmanager
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.stats import spearmanr

from sare import stages
from sare.cli.main import main
from sare.config import load_recipe
from sare.data.mesh_io import load_fragment
from sare.errors import SareError
from sare.plugins import load_plugins
from sare.sweep_points import expand

ROOT = Path(__file__).resolve().parents[1]
QUICKSTART = ROOT / "recipes" / "quickstart.yaml"
MODEL = {
    "encoder": {"name": "shapevae", "width": 32, "heads": 2, "num_layers": 1, "embed_dim": 16, "num_freqs": 4, "frozen": False},
    "backbone": {"name": "dit", "width": 32, "num_layers": 2, "heads": 2, "ff_mult": 2, "time_dim": 32, "fourier_freqs": 4},
    "heads": ["fracture", "contact"], "head_layer": 1, "max_parts": 8, "fourier_freqs": 4,
}
META = {"model": MODEL, "timestep": "uniform", "sampler": {"name": "euler", "steps": 2},
        "data": {"queries": 96, "dense_per_query": 3, "min_dense": 64, "allocator": {"name": "area", "min_per_part": 8},
                 "max_parts": 8, "frac_tau": None, "contact_min_queries": 3, "canonical": "none"}}


def one_line(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err and len(err.splitlines()) == 1, err
    return err


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> dict[str, Path]:
    """A generated 3-piece fracture, its scrambled instance and a tiny random checkpoint."""
    from sare.model.build import build_model
    from sare.model.checkpoint import save_weights

    ws = tmp_path_factory.mktemp("round3")
    assert main(["data", "generate", "--out", str(ws / "ds"), "--objects", "1", "--pieces", "3-3", "--fracturer", "planar", "--quiet"]) == 0
    frac = next((ws / "ds").glob("everyday/*/*/fractured_0"))
    assert main(["data", "scramble", str(frac), "--out", str(ws / "inst"), "--seed", "3"]) == 0
    save_weights(ws / "model.safetensors", build_model(MODEL, load_plugins().registry), META)
    return {"ws": ws, "frac": frac, "inst": ws / "inst", "ckpt": ws / "model.safetensors"}


def assemble_argv(world, out: Path, *extra: str, pieces: list[str] | None = None) -> list[str]:
    return ["assemble", *(pieces or [str(world["inst"])]), "--checkpoint", str(world["ckpt"]), "--out", str(out), *extra]


# -- 1. non-UTF-8 names and bytes ------------------------------------------------------------
@pytest.mark.parametrize("where", ["fragment", "out"])
def test_non_utf8_names_are_one_line_before_anything_is_written(world, tmp_path, capsys, where):
    base = os.fsencode(tmp_path)
    pieces = sorted(world["inst"].glob("piece_*.obj"))
    out = tmp_path / "asm"
    if where == "fragment":
        latin = Path(os.fsdecode(base + b"/pi\xe9ce_0.obj"))
        latin.write_bytes(pieces[0].read_bytes())
        argv = assemble_argv(world, out, pieces=[str(latin), *map(str, pieces[1:])])
        expected = "fragment file name pi\\xe9ce_0.obj is not valid UTF-8"
    else:
        out = Path(os.fsdecode(base + b"/r\xe9sultat"))
        argv = assemble_argv(world, out)
        expected = "r\\xe9sultat is not valid UTF-8"
    before = sorted(os.listdir(base))
    assert main(argv) == 2
    assert expected in one_line(capsys)
    assert sorted(os.listdir(base)) == before


@pytest.mark.parametrize("content, line", [(b"# caf\xe9\nbase: quickstart.yaml\n", 1), (b"base: quickstart.yaml\nrun:\n  name: caf\xe9\n", 3)])
def test_a_recipe_with_non_utf8_bytes_is_one_line(tmp_path, capsys, content, line):
    recipe = tmp_path / "latin1.yaml"
    recipe.write_bytes(content)
    for argv in (["config", str(recipe)], ["run", str(recipe), "--dry-run"]):
        assert main(argv) == 2
        assert f"{recipe}:{line}: not UTF-8 text (byte 0xe9); save the recipe as UTF-8" in one_line(capsys)


@pytest.mark.parametrize("step", ["write_glb", "write_preview", "write_contacts"])
def test_a_failing_assemble_writes_nothing(world, tmp_path, monkeypatch, step):
    from sare.assemble import assemble

    def fail(*args, **kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr(f"sare.viz.views.{step}", fail)
    with pytest.raises(RuntimeError, match="disk full"):
        assemble([str(world["inst"])], world["ckpt"], tmp_path / "asm", load_plugins().registry)
    assert not list(tmp_path.iterdir())  # no result, no temporary, no lock


# -- 2. assemble --out: non-empty, --force, lock ---------------------------------------------
@pytest.mark.parametrize("force", [False, True])
def test_assemble_refuses_a_used_out_unless_forced_and_force_leaves_no_stale_file(world, tmp_path, capsys, force):
    out = tmp_path / "asm"
    assert main(assemble_argv(world, out, "--gt", str(world["inst"] / "gt_poses.json"))) == 0
    assert (out / "gt.glb").is_file()
    report = json.loads((out / "report.json").read_text())  # item 12: each fragment's error beside its confidence
    assert sorted(report["gt"]["fragments"]) == sorted(report["fragment_order"])
    for name, row in report["gt"]["fragments"].items():
        assert row["confidence"] == report["confidence"][name] and row["correct"] == (row["part_cd"] < 0.01) and row["rmse_r_deg"] >= 0
    anchor_row = report["gt"]["fragments"][report["anchor"]]
    assert anchor_row["correct"] and anchor_row["part_cd"] < 1e-12 and anchor_row["rmse_r_deg"] < 1e-6
    first = {p.name: p.read_bytes() for p in out.iterdir()}
    capsys.readouterr()
    rc = main(assemble_argv(world, out, *(["--force"] if force else [])))
    if force:
        assert rc == 0 and not (out / "gt.glb").exists(), "a stale gt.glb of the earlier instance"
        closing = capsys.readouterr().out.strip().splitlines()[-1]
        assert sorted(re.search(r"wrote .*?/: (.*)$", closing).group(1).split(", ")) == sorted(p.name for p in out.iterdir())
    else:
        assert rc == 2 and f"--out {out} is not empty" in one_line(capsys)
        assert {p.name: p.read_bytes() for p in out.iterdir()} == first
    assert sorted(p.name for p in tmp_path.iterdir()) == [".asm.lock", "asm"]  # no temporary left


@pytest.mark.parametrize("force", [False, True])
def test_a_second_assemble_into_one_out_waits_and_never_mixes(world, tmp_path, monkeypatch, capsys, force):
    import sare.assemble as assemble_mod

    out, go = tmp_path / "asm", tmp_path / "go"
    holder = subprocess.Popen([sys.executable, "-c", textwrap.dedent(f"""
        import os, time
        from sare.locking import hold
        with hold({str(out)!r}):
            print("held", flush=True)
            begun = time.time()
            while not os.path.exists({str(go)!r}) and time.time() - begun < 60:  # the other assemble is about to write
                time.sleep(0.05)
            time.sleep(1.0)
            os.makedirs({str(out)!r})
            open(os.path.join({str(out)!r}, "poses.json"), "w").write("theirs")
        """)], stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline().strip() == "held"
    real = getattr(assemble_mod, "staged_dir", None)

    def staged(*args, **kwargs):
        go.touch()
        return real(*args, **kwargs)

    monkeypatch.setattr(assemble_mod, "staged_dir", staged, raising=False)
    rc = main(assemble_argv(world, out, *(["--force"] if force else [])))
    holder.wait()
    err = capsys.readouterr().err
    assert "waiting for the assembly" in err and f"pid {holder.pid}" in err, err
    if force:  # replaced as a whole, after the other writer finished
        assert rc == 0 and json.loads((out / "poses.json").read_text())["fragments"]
    else:
        assert rc == 2 and f"--out {out} is not empty" in err and (out / "poses.json").read_text() == "theirs"


# -- 3. workers die with their parent --------------------------------------------------------
def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state not in ("Z", "X")  # a zombie has ended (only its exit status waits to be read)


PARENTS = {
    "process_pool": """
        import time
        from multiprocessing import resource_tracker
        from sare.workers import process_pool
        pool = process_pool(2)
        futures = [pool.submit(time.sleep, 120) for _ in range(2)]
        while len(pool._processes) < 2 or not resource_tracker._resource_tracker._pid:
            time.sleep(0.2)
        print(" ".join(map(str, [*pool._processes, resource_tracker._resource_tracker._pid])), flush=True)
        time.sleep(120)
        """,
    "local_launcher": """
        import functools, os, threading, time
        from sare_launchers.local import LocalLauncher
        import jobs_for_test
        def report():
            while len([p for p in os.listdir(".") if p.endswith(".pid")]) < 2:
                time.sleep(0.2)
            time.sleep(0.5)
            print(" ".join(sorted(open(p).read() for p in os.listdir(".") if p.endswith(".pid"))), flush=True)
        threading.Thread(target=report, daemon=True).start()
        LocalLauncher(jobs=2).launch([functools.partial(jobs_for_test.job, i) for i in range(2)])
        """,
}


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads process states from /proc")
@pytest.mark.parametrize("parent", sorted(PARENTS))
def test_worker_processes_end_when_their_parent_is_killed(tmp_path, parent):
    (tmp_path / "jobs_for_test.py").write_text("import os, time\n\ndef job(i):\n    open(f'{i}.pid', 'w').write(str(os.getpid()))\n    time.sleep(120)\n")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.Popen([sys.executable, "-c", textwrap.dedent(PARENTS[parent])], cwd=tmp_path, env=env, stdout=subprocess.PIPE, text=True)
    try:
        pids = [int(p) for p in proc.stdout.readline().split()]
        assert len(pids) >= 2 and all(_alive(p) for p in pids)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        deadline = time.monotonic() + 15
        while any(_alive(p) for p in pids) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not [p for p in pids if _alive(p)], "orphaned worker processes"
    finally:
        proc.kill()
        for p in pids if "pids" in locals() else []:
            if _alive(p):
                os.kill(p, signal.SIGKILL)


# -- 4. one evaluation per point dir at a time -----------------------------------------------
@pytest.mark.parametrize("other_finishes", [True, False])
def test_a_second_evaluation_of_one_point_waits_and_reuses_the_result(tmp_path, monkeypatch, other_finishes):
    plugins = load_plugins()
    recipe = load_recipe(QUICKSTART, [f"run.out={tmp_path}", "eval.registrar=null"])
    point = tmp_path / "point"
    done = json.dumps({"checkpoint": "x", "fingerprint": stages.fingerprint(recipe, plugins.registry)})
    holder = subprocess.Popen([sys.executable, "-c", textwrap.dedent(f"""
        import os, time
        from sare.locking import hold
        with hold({str(point)!r}, "evaluation"):
            print("held", flush=True)
            time.sleep(1.5)
            if {other_finishes}:
                os.makedirs({str(point)!r})
                open(os.path.join({str(point)!r}, "summary.json"), "w").write('{{"theirs": 1}}')
                open(os.path.join({str(point)!r}, "eval_done.json"), "w").write({done!r})
        """)], stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline().strip() == "held"
    calls = []

    def evaluate(*args, **kwargs):
        calls.append(kwargs)
        (point / "summary.json").write_text('{"ours": 1}')
        return {"ours": 1}

    monkeypatch.setattr("sare.eval.evaluator.evaluate", evaluate)
    monkeypatch.setattr(stages, "load_checkpoint", lambda *a, **k: (SimpleNamespace(surface_head=None), {}))
    monkeypatch.setattr(stages, "make_dataset", lambda *a, **k: None)
    (tmp_path / "model.safetensors").write_bytes(b"weights")
    summary = stages.eval_stage(recipe, point, tmp_path / "model.safetensors", plugins, progress=False)
    holder.wait()
    assert summary == ({"theirs": 1} if other_finishes else {"ours": 1})
    assert len(calls) == (0 if other_finishes else 1)


# -- 5. checkpoint metadata bounded by the tensors present -----------------------------------
class TookTooLong(Exception):
    pass


@contextmanager
def time_limit(seconds: float):
    """Fail instead of waiting out a build that scales with a crafted layer count."""
    def expire(*_):
        raise TookTooLong(f"still running after {seconds} s")

    previous = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def crafted_copy(source: Path, out: Path, section: str | None, key: str, value) -> Path:
    """``source``'s tensors under metadata with one model setting replaced."""
    from safetensors import safe_open
    from safetensors.torch import load_file, save_file

    with safe_open(str(source), framework="pt") as fh:
        meta = json.loads(fh.metadata()["sare.model"])
    (meta["model"][section] if section else meta["model"])[key] = value
    save_file(load_file(str(source)), str(out), metadata={"sare.model": json.dumps(meta)})
    return out


BOUND = "crafted.safetensors: metadata key '{}' is {}, "


@pytest.mark.parametrize("section, key, value, message", [
    ("backbone", "width", 200000, BOUND.format("model.backbone.width", 200000) + r"larger than any dimension of the file's tensors under 'backbone.' \(128\)"),
    ("encoder", "width", 2**40, BOUND.format("model.encoder.width", 2**40) + "larger than any dimension"),  # a storage overflow while built
    ("backbone", "heads", 10**6, BOUND.format("model.backbone.heads", 10**6) + "larger than any dimension"),
    (None, "max_parts", 10**12, BOUND.format("model.max_parts", 10**12) + r"larger than any dimension of the file's tensors \(\d+\)"),
    ("backbone", "num_layers", 100000, BOUND.format("model.backbone.num_layers", 100000) + r"but the file holds at most \d stacked layers under 'backbone.'"),
    ("encoder", "num_layers", 100000, BOUND.format("model.encoder.num_layers", 100000) + r"but the file holds at most \d stacked layers under 'encoder.'"),
    ("backbone", "width", 64, r"weights do not match the architecture in its metadata.*shapes differ.*\[32, \d+\] in the file, \[64, \d+\] in the metadata"),
    (None, "heads", ["fracture", "contact", "partner"], r"weights do not match the architecture in its metadata.*tensors missing"),
])
def test_crafted_checkpoint_sizes_are_one_line_without_building_them(world, tmp_path, section, key, value, message):
    from sare.model.checkpoint import load_checkpoint

    crafted = crafted_copy(world["ckpt"], tmp_path / "crafted.safetensors", section, key, value)
    with time_limit(20), pytest.raises(SareError, match=message):
        load_checkpoint(crafted, load_plugins().registry)


def test_a_plugin_layer_count_no_table_names_stops_the_build_early(tmp_path):
    """A plugin's own count key (``blocks``) is bounded too: the build stops once it registers
    far more tensors than the file holds."""
    from sare.model.build import build_model
    from sare.model.checkpoint import load_checkpoint, save_weights

    (tmp_path / "plug").mkdir()
    (tmp_path / "plug" / "blocks_encoder.py").write_text(textwrap.dedent("""
        from torch import nn
        from sare.hookspecs import hookimpl
        from sare.interfaces import Encoder

        class BlocksEncoder(Encoder):
            def __init__(self, blocks: int = 2):
                super().__init__()
                self.latent_dim = 8
                self.stack = nn.ModuleList(nn.Linear(8, 8) for _ in range(blocks))

            def forward(self, batch):
                raise NotImplementedError

        @hookimpl
        def register_components(register):
            register("encoder", "blocks_encoder", BlocksEncoder, "a stack of linear layers")
        """))
    registry = load_plugins(tmp_path / "plug").registry
    model = {**MODEL, "encoder": {"name": "blocks_encoder", "blocks": 2}}
    save_weights(tmp_path / "plain.safetensors", build_model(model, registry), {**META, "model": model})
    assert load_checkpoint(tmp_path / "plain.safetensors", registry)[0].encoder.stack[1].out_features == 8
    crafted = crafted_copy(tmp_path / "plain.safetensors", tmp_path / "crafted.safetensors", "encoder", "blocks", 10**6)
    with time_limit(20), pytest.raises(SareError, match=r"crafted.safetensors: the model in its metadata registers more than \d+ tensors, "
                                                         r"the file holds \d+ \(its largest setting: 'model.encoder.blocks' = 1000000\)"):
        load_checkpoint(crafted, registry)


@pytest.mark.parametrize("names, widest", [
    (["a.layers.0.w", "a.layers.1.w", "a.layers.1.b", "a.final.0.w", "a.final.3.w"], 2),
    (["enc.enc0.block0.w", "enc.enc1.block0.w", "enc.enc1.block1.w", "enc.enc1.block2.w", "enc.enc1.block3.w"], 4),
    (["mlp.0.weight", "mlp.2.weight", "mlp.4.weight", "norm.weight"], 3),
    (["layers0"], 0),  # a tensor's own name is no child
])
def test_widest_stack_counts_indexed_siblings(names, widest):
    from sare.model.meta_bounds import widest_stack

    assert widest_stack(names) == widest


# -- 6. unbounded or unchecked values ---------------------------------------------------------
@pytest.mark.parametrize("argv, expected", [
    (["assemble", "{inst}", "--checkpoint", "{ws}/missing.safetensors", "--out", "{tmp}/a", "--samples", "1000000000"],
     "argument --samples: must be <= 64, got 1000000000"),
    (["config", str(QUICKSTART), "eval.samples=100000"], "'eval.samples' must be <= 64, got 100000"),
    (["run", str(QUICKSTART), "run.out={tmp}/runs", "train.precision=fp8", "--dry-run"], "train.precision: 'fp8' is not a precision"),
    (["run", str(QUICKSTART), "run.out={tmp}/runs", "eval.precision=bf61", "--dry-run"], "eval.precision: 'bf61' is not a precision"),
    (["run", str(QUICKSTART), "run.out={tmp}/runs", "train.loggers=[tensorboard]", "--dry-run"],
     "train.loggers.0: 'tensorboard' needs the tensorboard package, which is not installed"),
    (["data", "scramble", "{tmp}/one", "--out", "{tmp}/s"], "holds one piece (piece_0.obj); a fracture to scramble needs at least 2"),
])
def test_unbounded_or_unchecked_values_are_refused_where_they_are_read(world, tmp_path, monkeypatch, capsys, argv, expected):
    monkeypatch.setitem(sys.modules, "tensorboard", None)  # as on an install without it
    (tmp_path / "one").mkdir()
    (tmp_path / "one" / "piece_0.obj").write_bytes((world["inst"] / "piece_0.obj").read_bytes())
    places = {"inst": str(world["inst"]), "ws": str(world["ws"]), "tmp": str(tmp_path)}
    assert main([a.format(**places) for a in argv]) == 2
    assert expected in one_line(capsys)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["one"]


# -- 7. a failed data generate leaves nothing that looks like data ----------------------------
@pytest.mark.parametrize("existing", [False, True])
def test_a_failed_generate_leaves_no_meta_json_and_no_lock(tmp_path, monkeypatch, capsys, existing):
    out = tmp_path / "ds"
    if existing:
        out.mkdir()  # an empty folder the user made for it
    monkeypatch.setattr("sare.data.generate._fracture", lambda *a, **k: (_ for _ in ()).throw(SareError("cannot fracture")))
    assert main(["data", "generate", "--out", str(out), "--objects", "2", "--pieces", "2-3", "--fracturer", "planar", "--quiet"]) == 2
    assert "cannot fracture" in one_line(capsys)
    assert sorted(p.name for p in tmp_path.iterdir()) == (["ds"] if existing else [])
    assert not existing or not list(out.iterdir())


@pytest.mark.parametrize("how", ["cli", "recipe"])
def test_too_many_pieces_for_the_fracturer_names_the_setting_before_any_write(tmp_path, capsys, how):
    out = tmp_path / "ds"
    if how == "cli":
        assert main(["data", "generate", "--out", str(out), "--objects", "1", "--pieces", "60-70", "--fracturer", "planar"]) == 2
        err = one_line(capsys)
    else:
        recipe = load_recipe(QUICKSTART, [f"data.root={out}", "data.generate.pieces=60-70", "data.generate.fracturer={name: planar}"])
        with pytest.raises(SareError) as info:
            stages.data_stage(recipe, load_plugins().registry)
        err = str(info.value)
    assert "max_pieces=64" in err and "--max-pieces 70" in err and "data.generate.fracturer.max_pieces" in err, err
    assert not list(tmp_path.iterdir())


# -- 8. environment variables in recipes ------------------------------------------------------
@pytest.mark.parametrize("argv, key", [
    (["config", str(QUICKSTART), "run.name=${oc.env:SARE_TEST_SECRET}"], "run.name"),
    (["config", str(QUICKSTART), "model.encoder.checkpoint=${oc.decode:${oc.env:SARE_TEST_SECRET}}"], "model.encoder.checkpoint"),
    (["run", str(QUICKSTART), "run.out={tmp}", "-m", "run.name=a,${oc.env:SARE_TEST_SECRET}", "--dry-run"], "run.name"),
])
def test_a_recipe_reading_the_environment_is_refused_unless_allowed(tmp_path, monkeypatch, capsys, argv, key):
    monkeypatch.setenv("SARE_TEST_SECRET", "hunter2")
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    assert main(argv) == 2
    err = one_line(capsys)
    assert f"'{key}' reads an environment variable (oc.env)" in err and "SARE_ALLOW_ENV=1" in err and "hunter2" not in err
    assert not list(tmp_path.iterdir())
    monkeypatch.setenv("SARE_ALLOW_ENV", "1")
    assert main(argv) == 0
    assert "hunter2" in capsys.readouterr().out or argv[0] == "run"


def test_sweep_points_are_checked_for_environment_reads_too(monkeypatch):
    monkeypatch.setenv("SARE_TEST_SECRET", "hunter2")
    with pytest.raises(SareError, match="sweep point .*'run.name' reads an environment variable"):
        expand(load_recipe(QUICKSTART), ["run.name=a,${oc.env:SARE_TEST_SECRET}"])


# -- 9. no writes outside the output folder ---------------------------------------------------
@pytest.mark.parametrize("run_out", ["relative/runs", "ABS"])
def test_submitit_folder_lies_under_run_out(tmp_path, monkeypatch, run_out):
    from sare.sweep import _launcher

    monkeypatch.chdir(tmp_path)
    out = str(tmp_path / "abs_runs") if run_out == "ABS" else run_out
    recipe = load_recipe(QUICKSTART, [f"run.out={out}", "run.launcher={name: submitit, cluster: local}"])
    assert _launcher(recipe, load_plugins().registry, 2).folder == str(Path(out) / "_submitit" / "%j")
    explicit = load_recipe(QUICKSTART, [f"run.out={out}", "run.launcher={name: submitit, folder: logs/%j}"])
    assert _launcher(explicit, load_plugins().registry, 2).folder == "logs/%j"  # what the recipe says, as given


@pytest.mark.parametrize("force", [False, True])
def test_scramble_never_empties_what_a_linked_out_points_to(world, tmp_path, capsys, force):
    target = tmp_path / "precious"
    target.mkdir()
    (target / "thesis.tex").write_text("years of work")
    (tmp_path / "link").symlink_to(target)
    assert main(["data", "scramble", str(world["frac"]), "--out", str(tmp_path / "link"), *(["--force"] if force else [])]) == 2
    assert f"--out {tmp_path / 'link'} is a symbolic link (to {target}); pass the folder itself" in one_line(capsys)
    assert [p.name for p in target.iterdir()] == ["thesis.tex"] and (tmp_path / "link").is_symlink()


# -- 10. progress without a terminal ----------------------------------------------------------
@pytest.mark.parametrize("command", ["generate", "assemble"])
def test_long_commands_print_progress_lines_without_a_terminal(world, tmp_path, capsys, command):
    if command == "generate":
        argv = ["data", "generate", "--out", str(tmp_path / "ds"), "--objects", "3", "--pieces", "2-3", "--fracturer", "planar", "--progress-seconds", "0"]
        pattern = r"^fracturing [123]/3  [\d.]+/s  elapsed \d:\d\d:\d\d  ETA (\d:\d\d:\d\d|\?)"
    else:
        argv = assemble_argv(world, tmp_path / "asm", "--progress-seconds", "0")
        pattern = r"^assemble: (reading|loading|sampling|writing) .* \(elapsed \d:\d\d:\d\d\)$"
    assert main(argv) == 0
    lines = [line for line in capsys.readouterr().out.splitlines() if re.match(pattern, line)]
    assert len(lines) >= (3 if command == "generate" else 1), lines


@pytest.mark.parametrize("width", [80, 120])
def test_the_training_bar_keeps_elapsed_and_eta_readable(width):
    from rich.console import Console

    from sare.train.trainer import _Bar

    bar = _Bar(2400, 120)
    bar.update(130, {"loss": 0.123456, "flow": 0.234567, "fracture": 0.345678, "contact": 0.456789, "partner": 0.5678})
    buf = io.StringIO()
    Console(file=buf, width=width, color_system=None, force_terminal=False).print(bar.bar.make_tasks_table(bar.bar.tasks))
    text = buf.getvalue()
    assert re.search(r"130/2400\s+\d:\d\d:\d\d\s+(\d:\d\d:\d\d|-:--:--)", text), text


def test_progress_lines_every_few_seconds(capsys, monkeypatch):
    from sare.progress import track

    clock = iter([0.0, 10.0, 20.0, 40.0, 45.0, 70.0])
    monkeypatch.setattr("sare.progress.time.monotonic", lambda: next(clock))
    assert list(track(range(5), "eval", seconds=30.0)) == list(range(5))
    lines = capsys.readouterr().out.splitlines()
    assert lines == ["eval 3/5  0.075/s  elapsed 0:00:40  ETA 0:00:27", "eval 5/5  0.0714/s  elapsed 0:01:10  ETA 0:00:00"]


class ScriptedJob:
    """A submitit job whose state follows a timeline on a fake clock: queued, running from
    ``start``, finished at ``end`` (failed or not)."""

    def __init__(self, now, start: float, end: float, fails: bool = False):
        self.now, self.start, self.end, self.fails = now, start, end, fails

    def done(self) -> bool:
        return self.now() >= self.end

    @property
    def state(self) -> str:
        return "RUNNING" if self.now() >= self.start else "PENDING"

    def exception(self):
        return RuntimeError("job died") if self.fails else None


def test_waiting_on_submitit_jobs_prints_their_counts_every_progress_seconds(monkeypatch, capsys):
    from sare_launchers.watch import wait_for

    clock = [0.0]
    monkeypatch.setattr("sare_launchers.watch.time.monotonic", lambda: clock[0])
    now = lambda: clock[0]  # noqa: E731
    jobs = [ScriptedJob(now, 0, 50), ScriptedJob(now, 10, 70, fails=True), ScriptedJob(now, 45, 95)]
    counts = wait_for(jobs, seconds=30, sleep=lambda s: clock.__setitem__(0, clock[0] + s))
    assert capsys.readouterr().out.splitlines() == [
        "submitit jobs: 0/3 done, 0 failed, 2 running, 1 waiting  elapsed 0:00:30",
        "submitit jobs: 1/3 done, 0 failed, 2 running, 0 waiting  elapsed 0:01:00",
        "submitit jobs: 1/3 done, 1 failed, 1 running, 0 waiting  elapsed 0:01:30",
        "submitit jobs: 2/3 done, 1 failed, 0 running, 0 waiting  elapsed 0:01:35",
    ]
    assert (counts.done, counts.failed) == (2, 1)


def test_a_submitit_sweep_prints_progress_at_the_recipes_pace(tmp_path, capsys):
    """Real jobs through submitit's local executor: lines while they run, at
    ``train.progress_seconds``, which the sweep hands the launcher."""
    import functools

    from sare.sweep import _launcher

    pytest.importorskip("submitit")
    recipe = load_recipe(QUICKSTART, [f"run.out={tmp_path}", "run.launcher={name: submitit, cluster: local}", "train.progress_seconds=0.5"])
    launcher = _launcher(recipe, load_plugins().registry, 2)
    assert launcher.launch([functools.partial(time.sleep, 2), functools.partial(sum, [1, 2])]) == [None, 3]
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith("submitit jobs: ")]
    # the short job may end before the first line: while the 2 s job runs, lines say so at the pace
    running = [line for line in lines if re.fullmatch(r"submitit jobs: [01]/2 done, 0 failed, [12] running, [01] waiting  elapsed 0:00:0\d", line)]
    assert len(running) >= 2, lines
    assert lines[-1].startswith("submitit jobs: 2/2 done, 0 failed, 0 running, 0 waiting  elapsed") and len(lines) >= 3, lines


# -- 11. a scrambled instance leaves no trace of the assembled frame -------------------------
@pytest.mark.parametrize("rotate", [True, False])
def test_scramble_shuffles_vertex_and_face_order_and_moves_pieces_anywhere(world, tmp_path, rotate):
    from sare.data.scramble import scramble_fracture

    out = tmp_path / "inst"
    poses = scramble_fracture(world["frac"], out, seed=5, rotate=rotate)
    extent = 0.0
    for name, T in poses.items():
        original, moved = load_fragment(world["frac"] / name), load_fragment(out / name)
        extent = max(extent, float(np.ptp(original.vertices, axis=0).max()))
        back = moved.vertices @ T[:3, :3].T + T[:3, 3]
        dist, match = cKDTree(original.vertices).query(back)
        assert dist.max() < 1e-6 and len(set(match)) == len(match)  # the same vertices ...
        assert abs(spearmanr(np.arange(len(match)), match)[0]) < 0.3  # ... in an order unrelated to the original's
        faces = {frozenset(f) for f in match[moved.faces].tolist()}
        assert faces == {frozenset(f) for f in original.faces.tolist()}
        normals = np.cross(back[moved.faces[:, 1]] - back[moved.faces[:, 0]], back[moved.faces[:, 2]] - back[moved.faces[:, 0]])
        v = original.vertices
        ref = {frozenset(f): np.cross(v[f[1]] - v[f[0]], v[f[2]] - v[f[0]]) for f in original.faces.tolist()}
        assert all(np.dot(n, ref[frozenset(f)]) > 0 for n, f in zip(normals, match[moved.faces].tolist(), strict=True))  # windings kept
        order = [frozenset(f) for f in match[moved.faces].tolist()]
        assert abs(spearmanr(range(len(order)), [list(ref).index(f) for f in order])[0]) < 0.3  # faces shuffled too
        assert np.linalg.norm(moved.vertices.mean(axis=0)) > 0.05 * extent or np.linalg.norm(T[:3, 3]) > 0.05 * extent
    centres = np.array([load_fragment(out / n).vertices.mean(axis=0) for n in poses])
    assert np.linalg.norm(centres, axis=1).max() > 0.1 * extent  # not every piece's mean at the origin


@pytest.mark.parametrize("gt_out", ["hidden/truth.json", None])
def test_scramble_can_write_the_ground_truth_elsewhere(world, tmp_path, capsys, gt_out):
    argv = ["data", "scramble", str(world["frac"]), "--out", str(tmp_path / "inst"), "--seed", "5"]
    assert main(argv + (["--gt-out", str(tmp_path / gt_out)] if gt_out else [])) == 0
    gt = tmp_path / gt_out if gt_out else tmp_path / "inst" / "gt_poses.json"  # the default, as before
    names = [f["name"] for f in json.loads(gt.read_text())["fragments"]]
    assert names == [f"piece_{i}.obj" for i in range(3)]
    assert sorted(p.name for p in (tmp_path / "inst").iterdir()) == sorted(names if gt_out else [*names, "gt_poses.json"])
    assert f"ground truth: {gt}" in capsys.readouterr().out


# -- 12. what the views say about each fragment ----------------------------------------------
@pytest.mark.parametrize("with_gt", [False, True])
def test_preview_marks_the_anchor_and_shows_each_confidence(world, tmp_path, monkeypatch, with_gt):
    import sare.viz.preview as preview
    from sare.viz.views import write_views

    figures = []
    monkeypatch.setattr(preview, "save_figure", lambda fig, path: figures.append(fig) or path)
    frags = [load_fragment(p, name=p.name) for p in sorted(world["inst"].glob("piece_*.obj"))]
    names = [f.name for f in frags]
    report = {"anchor": names[1], "confidence": {names[0]: 0.25, names[1]: 1.0, names[2]: 0.19}, "fragment_order": names}
    if with_gt:
        report["gt"] = {"fragments": {names[0]: {"correct": True}, names[1]: {"correct": True}, names[2]: {"correct": False}}}
    write_views(tmp_path, frags, {n: np.eye(4) for n in names}, report)
    legend = [t.get_text() for t in figures[0].legends[0].get_texts()]
    verdicts = (", right", ", wrong") if with_gt else ("", "")
    assert legend == [f"{names[0]}: confidence 0.25{verdicts[0]}", f"{names[1]} (anchor)", f"{names[2]}: confidence 0.19{verdicts[1]}"]
    markers = [h.get_marker() for h in figures[0].legends[0].legend_handles]
    assert markers == ["o", "*", "o"]


@pytest.mark.parametrize("min_prob", [0.1, 0.67])
def test_contacts_draw_the_predicted_graph_and_mark_what_the_registrar_used(min_prob):
    from sare.viz.contacts import contact_figure

    names = [f"piece_{i}.obj" for i in range(5)]
    contact = np.full((5, 5), 0.8)
    contact[0, 4] = contact[4, 0] = 0.3  # below 0.67: drawn only at the lower threshold
    registration = {"placed": [0, 1, 2], "edges": [{"edge": [0, 1], "kept": True, "reason": "placed"},
                                                   {"edge": [1, 2], "kept": False, "reason": "overlap"}]}
    fig = contact_figure(names, contact, registration, min_prob=min_prob)
    ax = fig.axes[0]
    predicted = 10 if min_prob < 0.3 else 9
    assert len(ax.lines) == predicted  # every predicted pair, the registrar's two among them
    assert ax.get_title() == f"registrar: 1 used, 1 rejected, {predicted - 2} more predicted"
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert "used to place a fragment (not checked against the truth)" in legend
