"""Sweep runner and report, with the stage functions replaced by fast fakes (no training)."""

from __future__ import annotations

import csv
import functools
import json
import os
import shutil
import sys
from pathlib import Path

import pytest
from sare_launchers.local import LocalLauncher

from sare import stages, sweep
from sare.errors import SareError, UnknownComponentError
from sare.plugins import load_plugins
from sare.report import build_report, load_points


def run(recipe, *args, **kwargs):
    """``sare.sweep.run`` with a fresh plugin set."""
    return sweep.run(recipe, *args, plugins=load_plugins(), **kwargs)


class FakeStages:
    """Record every stage call; eval writes a summary whose PA is 0.1 * head_layer."""

    def __init__(self, monkeypatch, fail_label: str | None = None):
        self.data: list[str] = []
        self.train: list[Path] = []
        self.eval: list[tuple[Path, Path]] = []
        self.order: list[str] = []
        self.fail_label = fail_label
        monkeypatch.setattr(stages, "data_stage", self.data_stage)
        monkeypatch.setattr(stages, "train_stage", self.train_stage)
        monkeypatch.setattr(stages, "eval_stage", self.eval_stage)

    def data_stage(self, recipe, plugins=None):
        self.data.append(str(recipe.data.root))
        return Path(recipe.data.root)

    def train_stage(self, recipe, train_dir, plugins=None, progress=True):
        self.train.append(Path(train_dir))
        self.order.append("train")
        train_dir.mkdir(parents=True, exist_ok=True)
        (train_dir / "model.safetensors").write_bytes(b"weights")
        (train_dir / "train_done.json").write_text("{}")
        return train_dir / "model.safetensors"

    def eval_stage(self, recipe, out_dir, checkpoint, plugins=None, progress=True):
        self.eval.append((Path(out_dir), Path(checkpoint)))
        self.order.append("eval")
        if self.fail_label and Path(out_dir).name == self.fail_label:
            raise SareError("the evaluator broke")
        pa = 0.1 * int(recipe.model.head_layer)
        group = {"n": 4, "PA": pa, "CD": 0.002, "RMSE_R": 10.0, "RMSE_T": 0.05}
        summary = {"protocol": "garf", "overall": group, "buckets": {"K 2-20": group}, "time_per_object": 0.5, "parameters": 1234}
        (out_dir / "summary.json").write_text(json.dumps(summary))
        (out_dir / "eval_done.json").write_text(json.dumps({"fingerprint": stages.fingerprint(recipe, plugins.registry)}))
        return summary


@pytest.fixture
def recipe(tmp_path):
    path = tmp_path / "sweep.yaml"
    path.write_text(f"base: quickstart.yaml\nrun: {{name: s, out: {tmp_path / 'runs'}}}\ndata: {{root: {tmp_path / 'data'}}}\neval: {{registrar: null}}\n")
    return path


def test_points_sharing_a_train_key_train_once(recipe, monkeypatch, tmp_path):
    fake = FakeStages(monkeypatch)
    sweep_dir = run(recipe, multi=["eval.queries=64,128,256"])
    assert sweep_dir == tmp_path / "runs" / "s"
    assert fake.data == [str(tmp_path / "data")]
    assert len(fake.train) == 1 and fake.train[0].parent == sweep_dir.parent / "_train"
    assert [d.name for d, _ in fake.eval] == ["queries=64", "queries=128", "queries=256"]
    assert {c for _, c in fake.eval} == {fake.train[0] / "model.safetensors"}
    for d, _ in fake.eval:
        assert (d / "resolved.yaml").is_file()
    assert len(load_points(sweep_dir)[1]) == 3 and (sweep_dir / "results.md").is_file()


def test_a_section_axis_reports_what_each_point_set(recipe, monkeypatch):
    """Sweeping a whole section (``eval: [{...}, {...}]``) lists the keys each point set, not the
    point's entire resolved section."""
    FakeStages(monkeypatch)
    sweep_dir = run(recipe, multi=["eval={queries: 64},{queries: 128}"])
    keys, points = load_points(sweep_dir)
    assert keys == ["eval"] and [p.values["eval"] for p in points] == [{"queries": 64}, {"queries": 128}]
    table = (sweep_dir / "results.md").read_text()
    assert "| queries=64 |" in table and "sampler=" not in table


def test_distinct_train_keys_each_train_then_eval(recipe, monkeypatch):
    fake = FakeStages(monkeypatch)
    sweep_dir = run(recipe, multi=["model.heads=[],[contact]", "model.head_layer=1,2", "eval.queries=64,128"])
    assert len(fake.data) == 1
    assert len({d.name for d in fake.train}) == 4 and len(fake.eval) == 8
    assert fake.order == ["train"] * 4 + ["eval"] * 8  # every training before the first evaluation
    for name in ("pa_vs_model_heads.png", "pa_vs_model_head_layer.png", "pa_vs_eval_queries.png", "pa_by_bucket.png"):
        assert (sweep_dir / name).read_bytes()[:4] == b"\x89PNG"


def test_rerun_after_a_kill_redoes_only_the_unfinished_point(recipe, monkeypatch):
    fake = FakeStages(monkeypatch)
    sweep_dir = run(recipe, multi=["model.head_layer=1,2"])
    (sweep_dir / "head_layer=2" / "eval_done.json").unlink()  # killed after summary.json, before the marker,
    shutil.rmtree(sweep_dir.parent / "_eval")  # so never stored for other sweeps either
    fake.train.clear()
    fake.eval.clear()
    run(recipe, multi=["model.head_layer=1,2"])
    assert fake.train == []
    assert [d.name for d, _ in fake.eval] == ["head_layer=2"]


def test_a_point_whose_recipe_changed_is_evaluated_again(recipe, monkeypatch):
    fake = FakeStages(monkeypatch)
    run(recipe, multi=["model.head_layer=1,2"])
    fake.train.clear()
    fake.eval.clear()
    run(recipe, ["eval.sampler.steps=5"], multi=["model.head_layer=1,2"])  # e.g. an edited recipe file
    assert fake.train == []  # training settings unchanged: checkpoints reused
    assert sorted(d.name for d, _ in fake.eval) == ["head_layer=1", "head_layer=2"]
    fake.eval.clear()
    run(recipe, ["eval.sampler.steps=5"], multi=["model.head_layer=1,2"])
    assert fake.eval == []


def test_a_failed_point_is_reported_and_the_others_finish(recipe, monkeypatch):
    fake = FakeStages(monkeypatch, fail_label="head_layer=1")
    with pytest.raises(SareError, match=r"1 job\(s\) failed \(head_layer=1\).*the evaluator broke"):
        run(recipe, multi=["model.head_layer=1,2"])
    sweep_dir = Path(str(fake.eval[0][0].parent))
    assert "SareError: the evaluator broke" in (sweep_dir / "head_layer=1" / "eval_error.txt").read_text()
    assert [p.label for p in load_points(sweep_dir)[1]] == ["head_layer=2"]


def test_run_stages_are_honoured(recipe, monkeypatch):
    fake = FakeStages(monkeypatch)
    run(recipe, ["run.stages=[train]"], ["model.head_layer=1,2"])
    assert fake.data == [] and len(fake.train) == 2 and fake.eval == []


def test_eval_without_a_checkpoint_fails_with_a_hint(recipe, monkeypatch):
    FakeStages(monkeypatch)
    with pytest.raises(SareError, match=r"no trained checkpoint.*add 'train' to run.stages"):
        run(recipe, ["run.stages=[eval]"])


def test_dry_run_validates_and_runs_nothing(recipe, monkeypatch, capsys):
    fake = FakeStages(monkeypatch)
    sweep_dir = run(recipe, multi=["model.head_layer=1,2"], dry_run=True)
    out = capsys.readouterr().out
    assert "head_layer=1" in out and "head_layer=2" in out and "pending" in out
    assert fake.data == fake.train == fake.eval == [] and not sweep_dir.exists()


def test_unknown_component_fails_before_any_stage(recipe, monkeypatch):
    fake = FakeStages(monkeypatch)
    with pytest.raises(UnknownComponentError, match="shapevae"):
        run(recipe, ["model.encoder.name=shapevea"])
    with pytest.raises(SareError, match=r"model\.heads\.0\.weigth.*'weight'"):
        run(recipe, ["model.heads=[{name: fracture, weigth: 1}]"])
    with pytest.raises(SareError, match=r"eval\.sampler.*steps must be >= 1"):
        run(recipe, ["eval.sampler.steps=0"])
    assert fake.data == fake.train == []


def test_local_launcher_runs_jobs_in_spawned_workers_in_order():
    one, pid, three = LocalLauncher(jobs=2).launch([functools.partial(int, "1"), os.getpid, functools.partial(int, "3")])
    assert (one, three) == (1, 3) and pid != os.getpid()
    assert LocalLauncher(jobs=1).launch([os.getpid]) == [os.getpid()]  # inline


# -- report ------------------------------------------------------------------------------------
def fake_point(sweep_dir: Path, label: str, queries: int, pa: float, buckets: dict[str, float]) -> None:
    d = sweep_dir / label
    d.mkdir(parents=True)
    (d / "resolved.yaml").write_text(f"recipe:\n  eval: {{queries: {queries}}}\n  run: {{name: t}}\n")
    group = lambda p: {"n": 3, "PA": p, "CD": 0.0042, "RMSE_R": 12.5, "RMSE_T": 0.031}  # noqa: E731
    summary = {"protocol": "garf", "overall": group(pa), "buckets": {k: group(v) for k, v in buckets.items()},
               "time_per_object": 0.25, "parameters": 999}
    (d / "summary.json").write_text(json.dumps(summary))


def test_report_rows_from_summaries_in_display_units(tmp_path):
    sweep_dir = tmp_path / "t"
    fake_point(sweep_dir, "queries=64", 64, 0.5, {"K 2-20": 0.6, "everyday K 2-20": 0.6})
    fake_point(sweep_dir, "queries=128", 128, 0.75, {"K 2-20": 0.8, "K 21-50": 0.25})
    (sweep_dir / "queries=256").mkdir()  # unfinished point: no summary, no row
    (sweep_dir / "sweep.json").write_text(json.dumps({"axes": {"eval.queries": [64, 128, 256]},
                                                      "points": [{"label": f"queries={q}"} for q in (64, 128, 256)]}))
    md, csv_path, plots = build_report(sweep_dir)
    rows = list(csv.DictReader(csv_path.open()))
    assert [r["point"] for r in rows] == ["queries=64", "queries=128"]
    assert rows[0]["eval.queries"] == "64"
    assert float(rows[1]["PA_pct"]) == pytest.approx(75.0)
    assert float(rows[0]["CD_x1e-3"]) == pytest.approx(4.2)
    assert float(rows[0]["RMSE_T_x1e-2"]) == pytest.approx(3.1)
    assert float(rows[0]["RMSE_R_deg"]) == pytest.approx(12.5)
    assert float(rows[1]["PA_pct@K21-50"]) == pytest.approx(25.0) and rows[0]["PA_pct@K21-50"] == ""
    assert "everyday" not in ",".join(rows[0])  # subset groups are not K buckets
    text = md.read_text()
    assert "CD (×10⁻³)" in text and "| queries=128 | 128 | 3 | 75.00 | 4.20 |" in text
    assert [p.name for p in plots] == ["pa_vs_eval_queries.png", "pa_by_bucket.png"]
    assert all(p.read_bytes()[:4] == b"\x89PNG" for p in plots)


def test_report_without_sweep_json_uses_the_keys_that_differ(tmp_path):
    fake_point(tmp_path / "r", "a", 64, 0.5, {})
    fake_point(tmp_path / "r", "b", 128, 0.6, {})
    keys, points = load_points(tmp_path / "r")
    assert keys == ["eval.queries"] and [p.values for p in points] == [{"eval.queries": 64}, {"eval.queries": 128}]


def test_report_of_an_empty_dir_is_a_sare_error(tmp_path):
    with pytest.raises(SareError, match="no finished points"):
        build_report(tmp_path)


# -- caches that notice code changes ---------------------------------------------------------
def install_probe(site: Path, version: str, editable: bool) -> Path:
    """A distribution ``probe-plugin`` in ``site`` (a sys.path folder), registering the encoder
    ``probe`` through the entry point, as pip would install it (``editable``: with PEP 610's
    marker); returns its encoder module."""
    package = site / "probe_plugin"
    package.mkdir(parents=True, exist_ok=True)
    (package / "__init__.py").write_text(
        "from sare.hookspecs import hookimpl\n\n\n@hookimpl\ndef register_components(register):\n"
        "    register('encoder', 'probe', 'probe_plugin.encoder:ProbeEncoder')\n")
    module = package / "encoder.py"
    if not module.is_file():
        module.write_text("class ProbeEncoder:\n    def __init__(self, width: int = 4):\n        self.width = width\n")
    info = site / "probe_plugin-0.dist-info"
    info.mkdir(exist_ok=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: probe-plugin\nVersion: {version}\n")
    (info / "entry_points.txt").write_text("[sare]\nprobe = probe_plugin\n")
    (info / "top_level.txt").write_text("probe_plugin\n")
    if editable:
        (info / "direct_url.json").write_text(json.dumps({"url": f"file://{site}", "dir_info": {"editable": True}}))
    else:
        (info / "RECORD").write_text("".join(f"{f.relative_to(site)},,\n" for f in sorted(package.glob("*.py"))))
    return module


@pytest.fixture
def probe_sweep(recipe, monkeypatch, tmp_path):
    """Two points, one with the probe encoder; returns a runner giving (trained, evaluated) labels."""
    site = tmp_path / "site"
    site.mkdir()
    monkeypatch.syspath_prepend(str(site))
    for name in ("probe_plugin", "probe_plugin.encoder"):  # imported by an earlier test, from its own folder
        monkeypatch.delitem(sys.modules, name, raising=False)
    fake = FakeStages(monkeypatch)

    def again(**kwargs):
        fake.train.clear()
        fake.eval.clear()
        sweep.run(recipe, multi=["model.encoder=probe,shapevae"], plugins=load_plugins(), **kwargs)
        return len(fake.train), sorted(d.name for d, _ in fake.eval)

    return site, again


@pytest.mark.parametrize("editable", [True, False])
def test_bumping_a_components_version_invalidates_the_points_that_used_it(probe_sweep, editable):
    site, again = probe_sweep
    install_probe(site, "0.1.0", editable)
    assert again() == (2, ["encoder=probe", "encoder=shapevae"])
    assert again() == (0, [])
    install_probe(site, "0.2.0", editable)  # pip install -U probe-plugin
    assert again() == (1, ["encoder=probe"])


def test_editing_an_editable_components_code_invalidates_the_points_that_used_it(probe_sweep):
    site, again = probe_sweep
    module = install_probe(site, "0.1.0", editable=True)
    assert again() == (2, ["encoder=probe", "encoder=shapevae"])
    module.write_text(module.read_text() + "        self.pool = 'mean'  # was max\n")  # same version
    assert again() == (1, ["encoder=probe"])
    assert again() == (0, [])


def test_a_regular_installs_files_are_identified_by_its_version(probe_sweep):
    """A wheel install changes its files only with its version: they are not read for the keys."""
    site, again = probe_sweep
    module = install_probe(site, "0.1.0", editable=False)
    assert again() == (2, ["encoder=probe", "encoder=shapevae"])
    module.write_text(module.read_text() + "# touched\n")
    assert again() == (0, [])


def test_force_reruns_the_named_point_and_the_points_sharing_its_training(recipe, monkeypatch, tmp_path):
    fake = FakeStages(monkeypatch)
    sweep_dir = run(recipe, multi=["model.head_layer=1,2", "eval.queries=64,128"])
    (sweep_dir.parent / "_train" / "unrelated").mkdir()
    fake.train.clear()
    fake.eval.clear()
    run(recipe, multi=["model.head_layer=1,2", "eval.queries=64,128"], forced=["head_layer=2,queries=64"])
    assert len(fake.train) == 1  # head_layer=2's checkpoint, trained again
    assert sorted(d.name for d, _ in fake.eval) == ["head_layer=2,queries=128", "head_layer=2,queries=64"]
    assert (sweep_dir.parent / "_train" / "unrelated").is_dir()
    fake.train.clear()
    fake.eval.clear()
    run(recipe, multi=["model.head_layer=1,2"], forced=[])  # every point
    assert len(fake.train) == 2 and len(fake.eval) == 2
    with pytest.raises(SareError, match=r"--force: 'head_layer=9' is not a point of this sweep \(points: head_layer=1, head_layer=2\)"):
        run(recipe, multi=["model.head_layer=1,2"], forced=["head_layer=9"])


def test_force_on_the_command_line_with_overrides_anywhere(recipe, monkeypatch, tmp_path):
    import yaml

    from sare.cli.main import main

    fake = FakeStages(monkeypatch)
    assert main(["run", str(recipe), "--jobs", "1", "-m", "model.head_layer=1,2", "train.max_steps=5"]) == 0
    resolved = yaml.safe_load((tmp_path / "runs" / "s" / "head_layer=1" / "resolved.yaml").read_text())
    assert len(fake.train) == 2 and resolved["recipe"]["train"]["max_steps"] == 5
    fake.train.clear()
    fake.eval.clear()
    assert main(["run", str(recipe), "-m", "model.head_layer=1,2", "--force", "head_layer=1", "train.max_steps=5"]) == 0
    assert len(fake.train) == 1 and [d.name for d, _ in fake.eval] == ["head_layer=1"]


def test_dry_run_shows_a_half_trained_point_as_partial(recipe, monkeypatch, capsys):
    FakeStages(monkeypatch)
    p = sweep.plan(*_planned(recipe))
    state = p.train_dir(p.keys[1]) / "checkpoint" / "state.json"
    state.parent.mkdir(parents=True)
    state.write_text(json.dumps({"step": 7, "total": 20}))
    capsys.readouterr()
    run(recipe, multi=["model.head_layer=1,2"], dry_run=True)
    out = capsys.readouterr().out
    assert "partial (step 7)" in out and out.count("pending") == 1


def _planned(recipe):
    from sare.config import load_recipe
    from sare.sweep_points import expand

    plugins = load_plugins()
    loaded = load_recipe(recipe)
    return loaded, expand(loaded, ["model.head_layer=1,2"]), plugins


# -- repeated work across sweeps -------------------------------------------------------------
def test_an_identical_evaluation_of_another_sweep_is_reused(recipe, monkeypatch, tmp_path):
    fake = FakeStages(monkeypatch)
    layer = run(recipe, multi=["model.head_layer=1,2"])
    fake.train.clear()
    fake.eval.clear()
    other = run(recipe, ["run.name=encoder"], multi=["model.head_layer=2,3"])
    assert [d.name for d, _ in fake.eval] == ["head_layer=3"]  # head_layer=2 is the layer sweep's
    assert (other / "head_layer=2" / "summary.json").read_text() == (layer / "head_layer=2" / "summary.json").read_text()
    assert [p.label for p in load_points(other)[1]] == ["head_layer=2", "head_layer=3"]
    fake.eval.clear()
    run(recipe, ["run.name=steps", "eval.sampler.steps=5"], multi=["model.head_layer=2"])
    assert [d.name for d, _ in fake.eval] == ["head_layer=2"]  # other eval settings: evaluated


def test_a_flow_mapping_without_the_space_yaml_needs_is_named(recipe, monkeypatch, capsys):
    from sare.cli.main import main

    fake = FakeStages(monkeypatch)
    assert main(["run", str(recipe), "--dry-run", "model.encoder={name:pointnet}"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "a colon needs a space after it" in err and "model.encoder='{name: pointnet}'" in err
    assert main(["run", str(recipe), "--jobs", "1", "--bogus"]) == 2
    assert "unrecognized arguments: --bogus" in capsys.readouterr().err
    assert fake.train == [] and fake.eval == []


def test_a_point_of_another_sweep_is_evaluated_again_after_its_checkpoint_is_retrained(recipe, monkeypatch, tmp_path):
    """Points evaluate the shared ``_train`` checkpoint through a link: retrained (another sweep's
    ``--force``), the link no longer matches and the point is not done."""
    fake = FakeStages(monkeypatch)
    first = run(recipe, multi=["model.head_layer=1"])
    (first / "head_layer=1" / "model.safetensors").write_bytes(b"weights")  # the evaluator's link
    (first / "head_layer=1" / "eval_done.json").write_text(json.dumps(
        {**json.loads((first / "head_layer=1" / "eval_done.json").read_text()), "checkpoint": str(fake.train[0] / "model.safetensors")}))
    fake.eval.clear()
    run(recipe, multi=["model.head_layer=1"])
    assert fake.eval == []
    (fake.train[0] / "model.safetensors").write_bytes(b"new weights")  # (another evaluation key, too)
    run(recipe, multi=["model.head_layer=1"])
    assert [d.name for d, _ in fake.eval] == ["head_layer=1"]


def test_force_without_the_train_stage_evaluates_again_only(recipe, monkeypatch):
    fake = FakeStages(monkeypatch)
    run(recipe, multi=["model.head_layer=1,2"])
    fake.train.clear()
    fake.eval.clear()
    run(recipe, ["run.stages=[eval]"], multi=["model.head_layer=1,2"], forced=["head_layer=1"])
    assert fake.train == [] and [d.name for d, _ in fake.eval] == ["head_layer=1"]
