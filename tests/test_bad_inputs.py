"""Every command against a table of bad inputs: exit code 2, one stderr line naming the file, flag
or key, no traceback, and nothing written (the workspace is unchanged, byte for byte).

A new bad input is one row of ``CASES``: (command line, text the error must contain). Placeholders:
``{ws}`` the workspace, ``{frac}`` a generated fracture folder, ``{inst}`` a scrambled instance
(pieces + gt_poses.json), ``{Q}`` the quickstart recipe, ``{runs}`` overrides that point a run into
the workspace, ``{latin}`` a fragment file and ``{latinout}`` an output folder whose names hold a
byte that is not UTF-8 (Latin-1 ``\xe9``).
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest
import torch
from safetensors.torch import save_file

from sare.cli.main import main
from sare.data.mesh_io import load_fragment, save_mesh
from sare.fragments import Fragment
from sare.model.build import build_model
from sare.model.checkpoint import save_weights
from sare.plugins import load_plugins

ROOT = Path(__file__).resolve().parents[1]
RUNS = "run.out={ws}/runs data.root={ws}/data"

CASES: list[tuple[str, str]] = [
    # sare plugins
    ("--plugins-dir {ws}/missing plugins", "--plugins-dir {ws}/missing: not a directory"),
    ("--plugins-dir {ws}/badplugins plugins", "plugin file {ws}/badplugins/broken.py failed to load (RuntimeError: boom)"),
    ("plugins --bogus", "unrecognized arguments: --bogus"),
    # sare run / sare config
    ("run {ws}/missing.yaml", "recipe not found: {ws}/missing.yaml"),
    ("run {Q} {runs} train.max_steps=-5", "'train.max_steps' must be >= 1, got -5"),
    ("run {Q} {runs} train.batch_size=0", "'train.batch_size' must be >= 1, got 0"),
    ("run {Q} {runs} train.checkpoint_every=0", "'train.checkpoint_every' must be >= 1, got 0"),
    ("run {Q} {runs} train.log_every=0", "'train.log_every' must be >= 1, got 0"),
    ("run {Q} {runs} data.queries=0", "'data.queries' must be >= 1, got 0"),
    ("run {Q} {runs} run.name=../..", "'run.name' must be a plain folder name"),
    ("run {Q} {runs} data.generate.subset=..", "'data.generate.subset' must be a plain folder name"),
    ("run {Q} {runs} data.generate.seed=-1", "'data.generate.seed' must be >= 0, got -1"),
    ("run {Q} {runs} data.generate.pieces=1-3", "'data.generate.pieces' must satisfy 2 <= A <= B"),
    ("run {Q} {runs} -m train.batch_size=4,0", "'train.batch_size' must be >= 1, got 0"),
    ("run {Q} run.out={ws}/afile data.root={ws}/data", "run.out/run.name {ws}/afile/quickstart lies under the file {ws}/afile"),
    ("run {Q} {runs} run.name=${{nope}}", "invalid value at 'run.name': Interpolation key 'nope' not found"),
    ("run {Q} --jobs 0", "--jobs must be >= 1"),
    ("config {Q} run.name=${{nope}}", "invalid value at 'run.name': Interpolation key 'nope' not found"),
    ("config {Q} train.lrr=1", "unknown key 'train.lrr'"),
    ("config {Q} eval.samples=0", "'eval.samples' must be >= 1, got 0"),
    ("config {Q} eval.samples=1000000000", "'eval.samples' must be <= 64, got 1000000000"),
    ("config {ws}/latin1.yaml", "{ws}/latin1.yaml:1: not UTF-8 text (byte 0xe9); save the recipe as UTF-8"),
    ("config {Q} run.name=${{oc.env:HOME}}", "'run.name' reads an environment variable (oc.env)"),
    ("run {Q} {runs} model.encoder.checkpoint=${{oc.env:HOME}}/x --dry-run", "'model.encoder.checkpoint' reads an environment variable"),
    ("run {Q} {runs} train.precision=fp8 --dry-run", "train.precision: 'fp8' is not a precision (fp32, bf16, fp16)"),
    # sare report
    ("report {ws}/missing", "run directory not found: {ws}/missing"),
    ("report {ws}/corrupt", "{ws}/corrupt/p/summary.json is corrupt"),
    # sare data generate (a new root under the workspace)
    ("data generate --out {ws}/gen --objects 2 --seed -1", "argument --seed: must be >= 0, got -1"),
    ("data generate --out {ws}/gen --objects 0", "argument --objects: must be >= 1, got 0"),
    ("data generate --out {ws}/gen --objects 2 --fractures 0", "argument --fractures: must be >= 1, got 0"),
    ("data generate --out {ws}/gen --objects 2 --roughness nan", "argument --roughness: must be a finite number >= 0, got nan"),
    ("data generate --out {ws}/gen --objects 2 --subset ..", "argument --subset: must be a plain folder name"),
    ("data generate --out {ws}/gen --objects 2 --pieces 1-3", "argument --pieces: must satisfy 2 <= A <= B, got '1-3'"),
    ("data generate --out {ws}/gen --objects 2 --val-fraction 1.5", "argument --val-fraction: must be in [0, 1], got 1.5"),
    ("data generate --out {ws}/gen --objects 2 --fracturer voronoj", "unknown fracturer 'voronoj'"),
    ("data generate --out {ws}/afile --objects 2", "--out {ws}/afile is a file, not a folder"),
    ("data generate --out {ws}/afile/sub --objects 2", "--out {ws}/afile/sub lies under the file {ws}/afile"),
    ("data generate --out {ws}/gen --objects 2 --pieces 2-70", "breaks into at most max_pieces=64; lower --pieces (data.generate.pieces), or raise the limit: --max-pieces 70"),
    # sare data scramble
    ("data scramble {frac} --out {ws}/scr --seed -1", "argument --seed: must be >= 0, got -1"),
    ("data scramble {frac} --out {ws}/nonempty", "--out {ws}/nonempty is not empty"),
    ("data scramble {frac} --out {frac}", "overlaps the source fracture"),
    ("data scramble {frac} --out {frac}/sub --force", "overlaps the source fracture"),
    ("data scramble {frac} --out {ws}/afile", "--out {ws}/afile is a file, not a folder"),
    ("data scramble {frac} --out . --force", "--out . is the working directory or holds it"),
    ("data scramble {ws}/missing --out {ws}/scr", "no piece files (.obj/.ply) in {ws}/missing"),
    ("data scramble {ws}/junkfrac --out {ws}/scr", "{ws}/junkfrac holds one piece (piece_0.obj); a fracture to scramble needs at least 2"),
    ("data scramble {ws}/junk2 --out {ws}/scr", "junk2/piece_0.obj has no vertices"),
    ("data scramble {frac} --out {ws}/link --force", "--out {ws}/link is a symbolic link (to {ws}/nonempty); pass the folder itself"),
    ("data scramble {frac} --out {ws}/scr --gt-out {ws}/scr/gt.json", "--gt-out {ws}/scr/gt.json lies in --out {ws}/scr"),
    # sare data convert
    ("data convert {ws}/missing --out {ws}/x.hdf5", "Breaking Bad root not found: {ws}/missing"),
    ("data convert {ws}/ds --out {ws}/afile/x.hdf5", "folder {ws}/afile is a file, not a folder"),
    ("data convert {ws}/ds --out {ws}/ds", "--out {ws}/ds is a folder; give a file path"),
    ("data convert {ws}/pcroot --out {ws}/pc.hdf5 --layout garf", "GARF layout needs meshes, found a point cloud"),
    # sare score
    ("score --fragments {ws}/emptygt --pred {ws}/emptygt", "{ws}/emptygt/gt_poses.json: the 'fragments' list is empty"),
    ("score --fragments {inst} --pred {inst}/gt_poses.json --points 0", "--points must be positive, got 0"),
    ("score --fragments {ws}/missing --pred {inst}", "--fragments {ws}/missing is not a folder"),
    ("score --fragments {inst} --pred {inst}/gt_poses.json --seed -1", "argument --seed: must be >= 0, got -1"),
    ("score --fragments {inst} --pred {ws}/missing.json", "--pred: poses file not found: {ws}/missing.json"),
    # sare assemble
    ("assemble {inst}/piece_0.obj {inst}/piece_1.obj --checkpoint {ws}/c.safetensors --out {ws}/asm --samples 0", "argument --samples: must be >= 1, got 0"),
    ("assemble {inst}/piece_0.obj {inst}/piece_1.obj --checkpoint {ws}/c.safetensors --out {ws}/asm --steps 0", "argument --steps: must be >= 1, got 0"),
    ("assemble {inst}/piece_0.obj {inst}/piece_1.obj --checkpoint {ws}/c.safetensors --out {ws}/asm --seed -2", "argument --seed: must be >= 0, got -2"),
    ("assemble {inst}/piece_0.obj {inst}/piece_1.obj --checkpoint {ws}/badjson.safetensors --out {ws}/afile", "--out {ws}/afile is a file"),
    ("assemble {inst}/piece_0.obj {inst}/piece_1.obj --checkpoint {ws}/badjson.safetensors --out {ws}/asm", "badjson.safetensors: 'sare.model' metadata is not valid JSON"),
    ("assemble {inst}/piece_0.obj {inst}/piece_1.obj --checkpoint {ws}/nokeys.safetensors --out {ws}/asm", "nokeys.safetensors: 'sare.model' metadata lacks data, model.encoder"),
    ("assemble {inst}/piece_0.obj {inst}/piece_1.obj --run {ws}/nothing --out {ws}/asm", "--run {ws}/nothing: no resolved.yaml in it"),
    ("assemble {inst}/piece_0.obj {inst}/piece_1.obj --checkpoint {ws}/missing.safetensors --out {ws}/asm", "checkpoint not found: {ws}/missing.safetensors"),
    ("assemble {inst}/piece_1.obj {ws}/junkfrac/piece_0.obj --checkpoint {ws}/badjson.safetensors --out {ws}/asm", "junkfrac/piece_0.obj has no vertices"),
    ("assemble {inst}/piece_0.obj --checkpoint {ws}/badjson.safetensors --out {ws}/asm", "need at least 2 fragment files"),
    ("assemble {latin} {inst}/piece_1.obj --checkpoint {ws}/c.safetensors --out {ws}/asm", "fragment file name pi\\xe9ce_0.obj is not valid UTF-8"),
    ("assemble {inst}/piece_0.obj {inst}/piece_1.obj --checkpoint {ws}/c.safetensors --out {latinout}", "--out {ws}/asm\\xe9 is not valid UTF-8"),
    ("assemble {inst}/piece_0.obj {inst}/piece_1.obj --checkpoint {ws}/c.safetensors --out {ws}/nonempty", "--out {ws}/nonempty is not empty"),
    ("assemble {inst}/piece_0.obj {inst}/piece_1.obj --checkpoint {ws}/wide.safetensors --out {ws}/asm",
     "wide.safetensors: metadata key 'model.encoder.width' is 200000, larger than any dimension of the file's tensors under 'encoder.' (128)"),
    ("assemble {inst}/piece_0.obj {inst}/piece_1.obj --checkpoint {ws}/deep.safetensors --out {ws}/asm",
     "deep.safetensors: metadata key 'model.backbone.num_layers' is 1000, but the file holds at most 3 stacked layers under 'backbone.'"),
    ("assemble {inst}/piece_0.obj {inst}/piece_1.obj --checkpoint {ws}/parts.safetensors --out {ws}/asm",
     "parts.safetensors: metadata key 'model.max_parts' is 1000000000000, larger than any dimension of the file's tensors (256)"),
    ("assemble {inst}/piece_0.obj {inst}/piece_1.obj --checkpoint {ws}/c.safetensors --out {ws}/asm --samples 1000000000", "argument --samples: must be <= 64, got 1000000000"),
    ("assemble {inst}/piece_0.obj {inst}/piece_1.obj --checkpoint {ws}/c.safetensors --out {ws}/asm --steps 99999999", "argument --steps: must be <= 1000, got 99999999"),
]


@pytest.fixture(scope="module")
def workspace(tmp_path_factory) -> dict[str, str]:
    ws = tmp_path_factory.mktemp("bad_inputs")
    assert main(["data", "generate", "--out", str(ws / "ds"), "--objects", "2", "--pieces", "2-3", "--fracturer", "planar", "--quiet"]) == 0
    frac = next((ws / "ds").glob("everyday/*/*/fractured_0"))
    inst = ws / "inst"
    assert main(["data", "scramble", str(frac), "--out", str(inst)]) == 0
    (ws / "afile").write_text("not a folder\n")
    (ws / "nonempty").mkdir()
    (ws / "nonempty" / "piece_7.obj").write_text("v 0 0 0\n")
    (ws / "badplugins").mkdir()
    (ws / "badplugins" / "broken.py").write_text("raise RuntimeError('boom')\n")
    (ws / "junkfrac").mkdir()
    (ws / "junkfrac" / "piece_0.obj").write_bytes(bytes(range(256)) * 4)
    (ws / "junk2").mkdir()
    (ws / "junk2" / "piece_0.obj").write_bytes(bytes(range(256)) * 4)
    shutil.copy(inst / "piece_1.obj", ws / "junk2" / "piece_1.obj")
    (ws / "link").symlink_to(ws / "nonempty")
    latin = Path(os.fsdecode(os.fsencode(ws) + b"/latin/pi\xe9ce_0.obj"))
    latin.parent.mkdir()
    shutil.copy(inst / "piece_0.obj", latin)
    (ws / "latin1.yaml").write_bytes(b"# caf\xe9\nbase: quickstart.yaml\n")
    (ws / "emptygt").mkdir()
    for name in ("piece_0.obj", "piece_1.obj"):
        shutil.copy(inst / name, ws / "emptygt" / name)
    (ws / "emptygt" / "gt_poses.json").write_text('{"fragments": []}\n')
    (ws / "emptygt" / "poses.json").write_text('{"fragments": []}\n')
    frac_pc = ws / "pcroot" / "everyday" / "Thing" / "thing_000" / "fractured_0"  # point-cloud pieces
    for i in range(2):
        cloud = load_fragment(inst / f"piece_{i}.obj")
        save_mesh(Fragment(f"piece_{i}", cloud.vertices, None), frac_pc / f"piece_{i}.ply")
    (ws / "pcroot" / "data_split").mkdir()
    (ws / "pcroot" / "data_split" / "everyday.train.txt").write_text("everyday/Thing/thing_000\n")
    (ws / "pcroot" / "data_split" / "everyday.val.txt").write_text("")
    (ws / "corrupt" / "p").mkdir(parents=True)
    (ws / "corrupt" / "p" / "summary.json").write_text("{truncated")
    (ws / "corrupt" / "p" / "resolved.yaml").write_text("recipe: {}\n")
    weights = {"w": torch.zeros(1)}
    save_file(weights, str(ws / "badjson.safetensors"), metadata={"sare.model": "{not json"})
    save_file(weights, str(ws / "nokeys.safetensors"), metadata={"sare.model": json.dumps({"model": {"max_parts": 8}})})
    save_file(weights, str(ws / "c.safetensors"), metadata={"sare.model": "{}"})
    tiny = {"encoder": {"name": "shapevae", "width": 32, "heads": 2, "num_layers": 1, "embed_dim": 16, "num_freqs": 4, "frozen": False},
            "backbone": {"name": "dit", "width": 32, "num_layers": 1, "heads": 2, "ff_mult": 2}, "heads": ["fracture"], "head_layer": 1,
            "max_parts": 8, "fourier_freqs": 4}
    data = {"queries": 96, "dense_per_query": 3, "min_dense": 64, "allocator": {"name": "area", "min_per_part": 8}, "frac_tau": None}
    wide = {**tiny, "encoder": {**tiny["encoder"], "width": 200000}}  # crafted: a 160 GB model over a small file's tensors
    deep = {**tiny, "backbone": {**tiny["backbone"], "num_layers": 1000}}  # crafted: a long build even on the meta device
    parts = {**tiny, "max_parts": 10**12}
    weights = build_model(tiny, load_plugins().registry)
    for name, model in (("wide", wide), ("deep", deep), ("parts", parts)):
        save_weights(ws / f"{name}.safetensors", weights, {"model": model, "data": data, "sampler": {"name": "euler"}})
    return {"ws": str(ws), "frac": str(frac), "inst": str(inst), "Q": str(ROOT / "recipes" / "quickstart.yaml"),
            "latin": str(latin), "latinout": os.fsdecode(os.fsencode(ws) + b"/asm\xe9")}


def snapshot(root: Path) -> dict[str, tuple[int, int]]:
    return {str(p.relative_to(root)): (p.stat().st_size if p.is_file() else -1, p.stat().st_mtime_ns) for p in root.rglob("*")}


@pytest.mark.parametrize("command, expected", CASES, ids=[c[0].split(" --")[0][:40] + f" [{i}]" for i, c in enumerate(CASES)])
def test_bad_input_is_one_line_exit_2_and_writes_nothing(workspace, command, expected, capsys, monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)  # nothing may land in the working directory either
    places = {**workspace, "runs": RUNS.format(**workspace)}
    argv = command.format(**places).split()
    before = snapshot(Path(workspace["ws"]))
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err and len(err.splitlines()) == 1, err
    assert err.startswith("sare: error: ") and expected.format(**places) in err, err
    assert snapshot(Path(workspace["ws"])) == before
    assert not list(tmp_path.iterdir())
