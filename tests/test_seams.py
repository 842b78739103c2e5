"""The seams between recipe, registry and stages: every reader through ``sare run``, a fracturer
from ``--plugins-dir`` in the data stage, one merge rule for component nodes."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.numpy import load_file

from sare import stages, sweep
from sare.cli.main import main
from sare.config import load_recipe
from sare.data.poses import write_poses
from sare.errors import SareError
from sare.hookspecs import hookimpl
from sare.interfaces import Head
from sare.plugins import load_plugins
from sare.sweep_points import expand

#: a tiny model and a two-step training: the readers, not the model, are under test
TINY = """\
base: quickstart.yaml
run: {{name: {name}, out: {out}, threads: 1}}
data:
  root: {root}
  generate: null
  reader: {reader}
  queries: 32
  allocator: {{name: area, min_per_part: 8}}
model:
  encoder: {{name: shapevae, width: 16, heads: 2, num_layers: 1, embed_dim: 8}}
  backbone: {{name: dit, width: 16, num_layers: 1, heads: 2, ff_mult: 1, time_dim: 16}}
  head_layer: 1
  surface_head: null
train: {{max_steps: 2, batch_size: 1, checkpoint_every: 2, loggers: []}}
eval: {{split: train, sampler: {{name: euler, steps: 2}}, registrar: null, batch_size: 1, points: 200}}
"""


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    """One generated object, one fracture, in every layout: Breaking Bad folders, the RPF and GARF
    HDF5 files ``sare data convert`` writes, and the fracture folder itself (identity poses)."""
    root = tmp_path_factory.mktemp("seams") / "bb"
    assert main(["data", "generate", "--out", str(root), "--objects", "1", "--pieces", "3-3", "--fractures", "1", "--seed", "4",
                 "--fracturer", "planar", "--quiet"]) == 0
    for layout in ("rpf", "garf"):
        assert main(["data", "convert", str(root), "--out", str(root / f"{layout}.hdf5"), "--layout", layout]) == 0
    (obj,) = (root / "data_split" / "everyday.train.txt").read_text().split()
    folder = root.parent / "folder"
    shutil.copytree(root / obj / "fractured_0", folder)
    write_poses(folder / "gt_poses.json", {p.name: np.eye(4) for p in folder.glob("piece_*")})
    return root


def run_tiny(tmp_path: Path, root: Path, name: str, reader: str, *extra: str) -> Path:
    recipe = tmp_path / f"{name}.yaml"
    recipe.write_text(TINY.format(name=name, out=tmp_path / "runs", root=root, reader=reader))
    assert main(["run", str(recipe), *extra]) == 0
    return tmp_path / "runs" / name / "default"


def test_every_reader_trains_and_evaluates_through_sare_run(dataset, tmp_path, capsys):
    readers = {
        "breaking_bad": "{name: breaking_bad, subset: everyday, max_parts: 5}",
        "rpf_hdf5": f"{{name: rpf_hdf5, path: {dataset / 'rpf.hdf5'}, max_parts: 5}}",
        "garf_hdf5": f"{{name: garf_hdf5, path: {dataset / 'garf.hdf5'}, max_parts: 5}}",
        "folder": f"{{name: folder, path: {dataset.parent / 'folder'}}}",
    }
    points = {name: run_tiny(tmp_path, dataset, name, node) for name, node in readers.items()}
    capsys.readouterr()
    weights = {name: load_file(str(p / "model.safetensors")) for name, p in points.items()}
    rows = {name: [json.loads(line) for line in (p / "results.jsonl").read_text().splitlines()] for name, p in points.items()}
    reference = rows["breaking_bad"]
    assert len(reference) == 1 and reference[0]["K"] == 3
    for name in readers:
        assert weights[name].keys() == weights["breaking_bad"].keys()
        assert all(np.array_equal(weights[name][k], weights["breaking_bad"][k]) for k in weights[name]), f"{name}: other weights"
        for got, want in zip(rows[name], reference, strict=True):
            for metric in ("K", "PA", "CD", "RMSE_R", "RMSE_T"):
                assert got[metric] == want[metric], f"{name}: {metric} {got[metric]} != {want[metric]}"


PLUGIN = '''
from sare.hookspecs import hookimpl
from sare_fracture.voronoi import PlanarFracturer


class LocalFracturer(PlanarFracturer):
    """The planar cells, registered from a file in --plugins-dir."""


@hookimpl
def register_components(register):
    register("fracturer", "local_planar", LocalFracturer)
'''


def test_plugins_dir_fracturer_generates_data_through_sare_run(tmp_path, capsys):
    plugin_dir = tmp_path / "local_plugins"
    plugin_dir.mkdir()
    (plugin_dir / "local_fracturer.py").write_text(PLUGIN)
    root = tmp_path / "data"
    recipe = tmp_path / "gen.yaml"
    recipe.write_text(f"base: quickstart.yaml\nrun: {{name: gen, out: {tmp_path / 'runs'}, stages: [data]}}\n"
                      f"data:\n  root: {root}\n  generate: {{objects: 2, pieces: '2-2', fractures: 1, fracturer: {{name: local_planar}}}}\n")
    assert main(["--plugins-dir", str(plugin_dir), "run", str(recipe)]) == 0, capsys.readouterr().err
    assert json.loads((root / "meta.json").read_text())["fracturer"] == {"name": "local_planar"}
    assert len(list(root.glob("everyday/*/*/fractured_0/piece_*.obj"))) == 4  # two objects, two pieces each
    # without the plugin the same recipe is refused before anything runs, naming the key
    assert main(["run", str(recipe)]) == 2
    assert "unknown fracturer 'local_planar' at 'data.generate.fracturer.name'" in capsys.readouterr().err


def test_the_data_stage_uses_the_plugin_set_it_is_given(tmp_path):
    """A plugin registered in-process (no directory a worker could reload) reaches the data stage."""
    namespace: dict = {}
    exec(compile(PLUGIN, "local_fracturer.py", "exec"), namespace)
    plugin = type("LocalPlugin", (), {"register_components": staticmethod(namespace["register_components"])})
    root = tmp_path / "data"
    recipe = tmp_path / "gen.yaml"
    recipe.write_text(f"base: quickstart.yaml\nrun: {{name: gen, out: {tmp_path / 'runs'}, stages: [data]}}\n"
                      f"data:\n  root: {root}\n  generate: {{objects: 1, pieces: '2-2', fractures: 1, fracturer: {{name: local_planar}}}}\n")
    sweep.run(recipe, plugins=load_plugins(extra=(plugin,)))
    assert len(list(root.glob("everyday/*/*/fractured_0/piece_*.obj"))) == 2


def write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_one_merge_rule_for_base_chains_overrides_and_sweeps(tmp_path):
    """Naming another component replaces the node; the same name (or none) merges into it."""
    renamed = write(tmp_path / "renamed.yaml", "base: quickstart.yaml\nmodel: {encoder: {name: ptv3, grid_size: 0.05}}\n")
    tuned = write(tmp_path / "tuned.yaml", "base: quickstart.yaml\nmodel: {encoder: {name: shapevae, width: 32}}\n")
    unnamed = write(tmp_path / "unnamed.yaml", "base: quickstart.yaml\nmodel: {encoder: {width: 32}}\n")
    quickstart = dict(load_recipe("recipes/quickstart.yaml").model.encoder)
    assert dict(load_recipe(renamed).model.encoder) == {"name": "ptv3", "grid_size": 0.05}
    assert dict(load_recipe(tuned).model.encoder) == {**quickstart, "width": 32}
    assert dict(load_recipe(unnamed).model.encoder) == {**quickstart, "width": 32}
    # the schema's default node is inherited by the same rule: another reader drops breaking_bad's keys
    assert dict(load_recipe(write(tmp_path / "r.yaml", "data: {reader: {name: folder, path: x}}\n")).data.reader) == {"name": "folder", "path": "x"}
    # a command-line override, in every spelling, and a sweep point follow the same rule
    for override in ("model.encoder={name: ptv3, grid_size: 0.05}", "model.encoder.name=ptv3"):
        assert dict(load_recipe("recipes/quickstart.yaml", [override]).model.encoder)["name"] == "ptv3"
        assert "width" not in load_recipe("recipes/quickstart.yaml", [override]).model.encoder
    assert dict(load_recipe("recipes/quickstart.yaml", ["model.encoder={name: shapevae, width: 32}"]).model.encoder) == {**quickstart, "width": 32}
    points = expand(load_recipe("recipes/quickstart.yaml"), ["model.encoder={name: shapevae, width: 32},{name: ptv3}"])
    assert [dict(p.recipe.model.encoder) for p in points] == [{**quickstart, "width": 32}, {"name": "ptv3"}]
    # the ablation recipe's sweep names only the encoders: shapevae keeps quickstart's small node
    ablation = expand(load_recipe("recipes/ablation_encoder.yaml"))
    assert dict(ablation[0].recipe.model.encoder) == quickstart and dict(ablation[2].recipe.model.encoder) == {"name": "ptv3"}


def test_sare_config_validates_component_names_like_a_dry_run(capsys):
    assert main(["config", "recipes/quickstart.yaml", "model.encoder.name=shapevea"]) == 2
    err = capsys.readouterr().err
    assert "unknown encoder 'shapevea' at 'model.encoder.name'" in err and "Did you mean 'shapevae'?" in err
    assert main(["config", "recipes/quickstart.yaml", "model.backbone.widht=8"]) == 2
    assert "unknown key 'model.backbone.widht'" in capsys.readouterr().err
    assert main(["config", "recipes/sare_gen.yaml"]) == 0  # its data (data/breaking_bad) need not be there to print it


class _NoWeightHead(Head):
    target = "fracture"

    def __init__(self, width: int):
        super().__init__()
        self.proj = torch.nn.Linear(width, 1)

    def forward(self, h, batch):
        return self.proj(h)[:, 0]

    def loss(self, logits, batch):
        return logits.mean()


class _WordyBackbone:
    """Not a Backbone at all."""


class _BadPlugin:
    __name__ = "bad_plugin"

    @hookimpl
    def register_components(self, register):
        register("head", "no_weight", _NoWeightHead)
        register("backbone", "wordy", _WordyBackbone)


def test_check_interface_names_the_missing_declared_attribute_in_one_line():
    registry = load_plugins(extra=(_BadPlugin(),)).registry
    with pytest.raises(SareError) as missing:
        registry.build("head", {"name": "no_weight"}, key="model.heads.0", width=8)
    assert str(missing.value) == ("head 'no_weight' (_NoWeightHead) does not set it: sare.interfaces.Head declares 'weight: float', "
                                  "which the core reads")
    with pytest.raises(SareError, match=r"^backbone 'wordy' built _WordyBackbone, which is not a sare.interfaces.Backbone; subclass it$"):
        registry.build("backbone", {"name": "wordy"}, key="model.backbone")
    for kind in ("head", "backbone", "sampler", "launcher"):  # the built-ins declare everything they are read for
        node = {"name": registry.names(kind)[0]}
        registry.build(kind, node, key=kind, **{"head": {"width": 8}, "launcher": {"jobs": 1}}.get(kind, {}))


@pytest.mark.parametrize("name", ["shapevae", "toy_mlp"])
def test_freezing_lives_in_the_encoder_base(name, registry, batch):
    """A frozen encoder gives no gradients and stays in eval mode; the toy encoder, which has no
    freezing code of its own, gets it from the base."""
    params = {"shapevae": {"width": 16, "heads": 2, "num_layers": 1, "embed_dim": 8, "num_freqs": 4, "frozen": False}}.get(name, {})
    encoder = registry.build("encoder", {"name": name, **params}, key="model.encoder")
    assert encoder(batch).requires_grad and not encoder.frozen
    encoder.freeze()
    encoder.train()
    assert encoder.frozen and not encoder.training and not any(p.requires_grad for p in encoder.parameters())
    latent = encoder(batch)
    assert not latent.requires_grad and latent.shape == (batch.num_queries, encoder.latent_dim)
    if name == "shapevae":  # the constructor flag freezes through the same method
        frozen = registry.build("encoder", {"name": name, **params, "frozen": True}, key="model.encoder").train()
        assert frozen.frozen and not frozen.training and not frozen(batch).requires_grad


def test_train_key_and_fingerprint_complete_nodes_alike():
    """Spelling out a default changes neither the checkpoint's key nor the evaluation's
    fingerprint; another value changes the fingerprint, and the key when it is a training node."""
    registry = load_plugins().registry
    key, mark = stages.train_key, stages.fingerprint

    def recipe(*overrides: str):
        return load_recipe("recipes/quickstart.yaml", list(overrides))

    bare = recipe("eval.allocator={name: area}")
    spelled = recipe("eval.allocator={name: area, min_per_part: 20}", "data.reader.fracture_glob='fractured_*,mode_*'")
    assert key(bare, registry) == key(spelled, registry) and mark(bare, registry) == mark(spelled, registry)
    other_eval = recipe("eval.allocator={name: area, min_per_part: 21}")
    assert key(other_eval, registry) == key(bare, registry) and mark(other_eval, registry) != mark(bare, registry)
    other_training = recipe("eval.allocator={name: area}", "data.allocator.min_per_part=17")
    assert key(other_training, registry) != key(bare, registry) and mark(other_training, registry) != mark(bare, registry)


def test_registrar_worker_count_is_not_part_of_the_evaluation_fingerprint():
    """eval.workers changes how many processes compute an evaluation, not its numbers: finished
    evaluations stay valid when it changes; another eval key still counts."""
    registry = load_plugins().registry
    one, two = (load_recipe("recipes/quickstart.yaml", [f"eval.workers={n}"]) for n in (1, 2))
    assert stages.fingerprint(one, registry) == stages.fingerprint(two, registry)
    other = load_recipe("recipes/quickstart.yaml", ["eval.workers=2", "eval.registrar_labels=none"])
    assert stages.fingerprint(other, registry) != stages.fingerprint(two, registry)


def test_a_change_to_the_inference_code_is_a_new_evaluation(monkeypatch):
    """A finished evaluation is not reused once the core inference path's code changes (its
    digest), while the checkpoint's key stays."""
    import sare.provenance as provenance

    registry = load_plugins().registry
    recipe = load_recipe("recipes/quickstart.yaml", [])
    before, key = stages.fingerprint(recipe, registry), stages.train_key(recipe, registry)
    digest = provenance.source_digest
    monkeypatch.setattr(provenance, "source_digest", lambda impl: "edited" if impl == "sare.inference:_" else digest(impl))
    assert stages.fingerprint(recipe, registry) != before and stages.train_key(recipe, registry) == key


def test_an_unset_late_option_is_left_out_of_the_train_key(monkeypatch):
    """model.head_time came after checkpoints were trained: unset, it is not hashed (so their keys
    stand); set, it is, and the key changes."""
    registry = load_plugins().registry
    hashed = []
    digest = stages._digest
    monkeypatch.setattr(stages, "_digest", lambda parts: hashed.append(parts) or digest(parts))
    unset = stages.train_key(load_recipe("recipes/quickstart.yaml"), registry)
    assert "head_time" not in hashed[-1]["model"] and "head_layer" in hashed[-1]["model"]
    assert stages.train_key(load_recipe("recipes/quickstart.yaml", ["model.head_time=1.0"]), registry) != unset
    assert hashed[-1]["model"]["head_time"] == 1.0


def test_a_reader_of_absent_data_fails_the_dry_run_in_one_line(tmp_path, capsys):
    missing = tmp_path / "nowhere.hdf5"
    assert main(["run", "recipes/quickstart.yaml", f"run.out={tmp_path}", "data.generate=null", f"data.reader={{name: rpf_hdf5, path: {missing}}}",
                 "--dry-run"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"sare: error: HDF5 file not found: {missing}"


def test_a_job_sent_to_another_process_travels_without_the_plugin_set():
    import pickle

    job = sweep.PointJob("run: {}", "p", "eval", "/tmp/p", plugins_dir="/my/plugins", plugins=load_plugins())
    sent = pickle.loads(pickle.dumps(job))
    assert sent.plugins is None and sent.plugins_dir == "/my/plugins" and sent.label == "p" and job.plugins is not None
