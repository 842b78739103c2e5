"""The sweep runner behind ``sare run``: expand a recipe into points, validate every component,
generate data once, train each distinct checkpoint once, evaluate every point, write the table.

Layout under ``<run.out>/<run.name>/``::

    sweep.json                 axes and points (label, overrides, train key)
    ../_train/<train_key>/     one training dir per distinct checkpoint, shared by eval-only points
                               and by every recipe under the same run.out
    <point label>/             resolved.yaml, results.jsonl, summary.json, eval_done.json
    results.md, results.csv, *.png

Points whose ``eval_done.json`` matches their recipe are skipped, so rerunning an interrupted sweep redoes only
unfinished points. Trainings run first (through the launcher), evaluations after them.
"""

from __future__ import annotations

import json
import os
import traceback
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from sare import eval_cache, stages
from sare.config import load_recipe, sweep_axes, to_yaml
from sare.errors import ConfigError, SareError
from sare.plugins import Plugins, load_plugins
from sare.recipe_slots import Slot, node_name, recipe_nodes
from sare.registry import Registry
from sare.sweep_points import SweepPoint, expand

STAGES = ("data", "train", "eval")


@dataclass
class JobResult:
    label: str
    stage: str
    ok: bool
    directory: str
    error: str | None = None
    summary: dict[str, Any] | None = None


@dataclass(frozen=True)
class PointJob:
    """One stage of one point (or one shared training), as a picklable callable for launchers."""

    recipe: str  # the point's resolved recipe, YAML
    label: str
    stage: str  # "train" | "eval"
    directory: str  # training dir or point dir
    checkpoint: str | None = None
    plugins_dir: str | None = None
    progress: bool = False
    #: the caller's plugin set, for a job run in its process; a job sent to another process
    #: travels without it and loads the plugins again (entry points and ``plugins_dir``)
    plugins: Plugins | None = field(default=None, compare=False, repr=False)

    def __call__(self) -> JobResult:
        return execute(self)

    def __getstate__(self) -> dict[str, Any]:
        return {**self.__dict__, "plugins": None}


def execute(job: PointJob) -> JobResult:
    """Run one job; failures come back in the result (traceback in ``<dir>/<stage>_error.txt``)."""
    recipe = OmegaConf.create(job.recipe)
    plugins = job.plugins or load_plugins(job.plugins_dir)
    directory = Path(job.directory)
    error_file = directory / f"{job.stage}_error.txt"
    try:
        if job.stage == "train":
            stages.train_stage(recipe, directory, plugins, progress=job.progress)
            if not (directory / "train_done.json").is_file():
                raise SareError(f"training in {directory} stopped before its last step (train.max_minutes?); rerun to resume")
            summary = None
        else:
            summary = stages.eval_stage(recipe, directory, Path(str(job.checkpoint)), plugins, progress=job.progress)
    except Exception as exc:  # one point failing must not stop the others
        directory.mkdir(parents=True, exist_ok=True)
        error_file.write_text(traceback.format_exc())
        message = str(exc).splitlines()[0] if str(exc) else ""
        return JobResult(job.label, job.stage, False, job.directory, f"{type(exc).__name__}: {message}")
    error_file.unlink(missing_ok=True)
    return JobResult(job.label, job.stage, True, job.directory, summary=summary)


# -- validation ------------------------------------------------------------------------------
def check_component(registry: Registry, slot: Slot, node: Any, key: str, recipe: DictConfig, data: bool = True) -> None:
    """Resolve a node's name and check its keys and types against the constructor signature;
    build it when that is cheap, or (a reader, with ``data``) when its data should be there:
    ``data.generate`` is off or has run."""
    requires = getattr(registry.resolve(slot.kind, node, key, slot.runtime).factory, "REQUIRES", None)
    if requires and not _installed(requires):  # e.g. a tensorboard logger: found now, not at the train stage
        raise ConfigError(f"{key}: '{node_name(node)}' needs the {requires} package, which is not installed: pip install {requires}")
    if slot.cheap:
        registry.build(slot.kind, node, key=key)
    elif data and slot.kind == "reader" and (recipe.data.generate is None or (Path(recipe.data.root) / "data_split").is_dir()):
        registry.build(slot.kind, node, key=key, root=str(recipe.data.root), split=str(recipe.eval.split))
    else:
        registry.resolve(slot.kind, node, key, slot.runtime)


def _installed(module: str) -> bool:
    import importlib.util
    import sys

    if module in sys.modules:  # imported already (or blocked: None)
        return sys.modules[module] is not None
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):
        return False


def validate(points: Sequence[SweepPoint], registry: Registry, data: bool = True) -> None:
    """Every component node of every point (each distinct node once), before any work starts;
    ``data=False`` leaves the data the readers read unopened."""
    from sare.precision import check_precision

    seen: set[str] = set()
    for point in points:
        bad = [s for s in point.recipe.run.stages if s not in STAGES]
        if bad:
            raise ConfigError(f"run.stages: unknown stage '{bad[0]}'; use a subset of {', '.join(STAGES)}")
        for key in ("train.precision", "eval.precision"):
            check_precision(str(OmegaConf.select(point.recipe, key)), key)
        for key, (slot, node) in recipe_nodes(point.recipe).items():
            ident = json.dumps([key, node, str(point.recipe.data.root)], sort_keys=True, default=str)
            if ident not in seen:
                seen.add(ident)
                check_component(registry, slot, node, key, point.recipe, data)


# -- planning --------------------------------------------------------------------------------
@dataclass
class Plan:
    sweep_dir: Path
    points: list[SweepPoint]
    labels: list[str]
    keys: list[str]
    stages: tuple[str, ...]
    registry: Registry
    groups: dict[str, list[int]] = field(default_factory=dict)  # train key -> point indices
    forced: set[int] = field(default_factory=set)  # points evaluated afresh (`--force`): no stored evaluation reused

    def point_dir(self, i: int) -> Path:
        return self.sweep_dir / self.labels[i]

    def eval_entry(self, i: int) -> Path:
        """Where point ``i``'s evaluation is stored for every sweep under the same ``run.out``."""
        checkpoint = self.train_dir(self.keys[i]) / "model.safetensors"
        return eval_cache.entry_dir(self.sweep_dir.parent, eval_cache.eval_key(self.points[i].recipe, self.registry, checkpoint))

    def train_dir(self, key: str) -> Path:
        """Shared by every recipe under the same ``run.out``: equal keys reuse one checkpoint."""
        return self.sweep_dir.parent / "_train" / key

    def done(self, i: int) -> bool:
        return stages.eval_done(self.points[i].recipe, self.point_dir(i), self.registry)

    def trained(self, key: str) -> bool:
        return (self.train_dir(key) / "train_done.json").is_file()

    def status(self, i: int) -> str:
        """done | trained | partial (step N) | pending, as ``--dry-run`` lists the point."""
        if self.done(i):
            return "done"
        if self.trained(self.keys[i]):
            return "trained"
        step = partial_step(self.train_dir(self.keys[i]))
        return f"partial (step {step})" if step else "pending"


def partial_step(train_dir: Path) -> int | None:
    """The step of an unfinished training's last checkpoint (None when it saved none)."""
    state = train_dir / "checkpoint" / "state.json"
    try:
        return int(json.loads(state.read_text())["step"]) if state.is_file() else None
    except (ValueError, KeyError, TypeError):
        return None


def unique_labels(points: Sequence[SweepPoint]) -> list[str]:
    """Point labels as directory names; points that format alike get ``_2``, ``_3`` suffixes."""
    labels, counts = [], {}
    for p in points:
        counts[p.label] = counts.get(p.label, 0) + 1
        labels.append(p.label if counts[p.label] == 1 else f"{p.label}_{counts[p.label]}")
    return labels


def plan(recipe: DictConfig, points: list[SweepPoint], plugins: Plugins) -> Plan:
    sweep_dir = Path(str(recipe.run.out)) / str(recipe.run.name)
    keys = [stages.train_key(p.recipe, plugins.registry) for p in points]
    result = Plan(sweep_dir, points, unique_labels(points), keys, tuple(str(s) for s in recipe.run.stages), plugins.registry)
    for i, key in enumerate(keys):
        result.groups.setdefault(key, []).append(i)
    return result


def print_plan(p: Plan) -> None:
    from rich.table import Table

    from sare.report import console

    table = Table(title=f"{p.sweep_dir}: {len(p.points)} points, {len(p.groups)} trainings, stages {'/'.join(p.stages)}")
    for col in ("point", "overrides", "train key", "status"):
        table.add_column(col)
    for i, point in enumerate(p.points):
        status = p.status(i)
        overrides = " ".join(f"{k}={json.dumps(v, separators=(',', ':'))}" for k, v in point.overrides.items()) or "-"
        table.add_row(p.labels[i], overrides, p.keys[i], status)
    console().print(table)


def write_sweep_json(p: Plan, axes: dict[str, list[Any]]) -> None:
    from sare.atomic import atomic_write_text

    doc = {"axes": axes, "points": [{"label": lab, "overrides": pt.overrides, "train_key": key} for lab, pt, key in zip(p.labels, p.points, p.keys, strict=True)]}
    p.sweep_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(p.sweep_dir / "sweep.json", json.dumps(doc, indent=1, default=str) + "\n")


# -- running ---------------------------------------------------------------------------------
def _launcher(recipe: DictConfig, registry: Registry, jobs: int) -> Any:
    return registry.build("launcher", recipe.run.launcher, key="run.launcher", jobs=jobs, out=str(recipe.run.out),
                          progress_seconds=float(recipe.train.progress_seconds))


def run_data(p: Plan, plugins: Plugins) -> None:
    """``data_stage`` once per distinct (root, generate) of the points."""
    seen = set()
    for point in p.points:
        ident = json.dumps([str(point.recipe.data.root), stages.container(point.recipe.data.generate)], sort_keys=True)
        if ident not in seen:
            seen.add(ident)
            stages.data_stage(point.recipe, plugins.registry)


def train_jobs(p: Plan, plugins: Plugins, progress: bool) -> list[PointJob]:
    jobs = []
    for key, members in p.groups.items():
        if p.trained(key) or ("eval" in p.stages and all(p.done(i) for i in members)):
            continue
        jobs.append(PointJob(to_yaml(p.points[members[0]].recipe), f"../_train/{key}", "train", str(p.train_dir(key)), None,
                             plugins.plugins_dir, progress, plugins))
    return jobs


def eval_jobs(p: Plan, plugins: Plugins, progress: bool) -> tuple[list[PointJob], list[JobResult]]:
    """The evaluations to run; a point whose evaluation another sweep already made (same inputs,
    :mod:`sare.eval_cache`) takes its files instead."""
    jobs, missing = [], []
    for i, point in enumerate(p.points):
        if p.done(i):
            continue
        checkpoint = p.train_dir(p.keys[i]) / "model.safetensors"
        if not p.trained(p.keys[i]):
            hint = "its training failed" if "train" in p.stages else "add 'train' to run.stages"
            missing.append(JobResult(p.labels[i], "eval", False, str(p.point_dir(i)), f"no trained checkpoint at {checkpoint} ({hint})"))
            continue
        if i not in p.forced and checkpoint.is_file() and eval_cache.reuse(p.eval_entry(i), p.point_dir(i), checkpoint) and p.done(i):
            print(f"{p.labels[i]}: evaluation reused from {p.eval_entry(i)}", flush=True)
            continue
        jobs.append(PointJob(to_yaml(point.recipe), p.labels[i], "eval", str(p.point_dir(i)), str(checkpoint), plugins.plugins_dir, progress, plugins))
    return jobs, missing


def publish_evaluations(p: Plan) -> None:
    """Store every finished point's evaluation for other sweeps (:mod:`sare.eval_cache`)."""
    for i in range(len(p.points)):
        if p.trained(p.keys[i]) and (p.train_dir(p.keys[i]) / "model.safetensors").is_file() and p.done(i):
            eval_cache.publish(p.point_dir(i), p.eval_entry(i), replace=i in p.forced)


def forced_points(p: Plan, labels: Sequence[str]) -> list[int]:
    """The indices of the points ``labels`` name (every point when empty); an unknown label is an error."""
    unknown = [lab for lab in labels if lab not in p.labels]
    if unknown:
        raise ConfigError(f"--force: '{unknown[0]}' is not a point of this sweep (points: {', '.join(p.labels)})")
    return [i for i, lab in enumerate(p.labels) if not labels or lab in labels]


def force(p: Plan, labels: Sequence[str]) -> None:
    """Forget the trainings and evaluations of the points ``labels`` name (every point when empty),
    so they run again: each training dir is removed under its lock; every point of the sweep that
    shares a removed training is evaluated again too."""
    chosen = forced_points(p, labels)
    keys = {p.keys[i] for i in chosen} if "train" in p.stages else set()  # without the train stage: evaluated again only
    for key in keys:
        forget_training(p.train_dir(key))
    for i, _ in enumerate(p.points):
        if i in chosen or p.keys[i] in keys:
            (p.point_dir(i) / "eval_done.json").unlink(missing_ok=True)
            p.forced.add(i)


def forget_training(train_dir: Path) -> None:
    """Remove a training dir (its checkpoint, marker and logs), holding its lock: a concurrent
    run training it finishes first."""
    import shutil
    import uuid

    from sare.atomic import TMP_SUFFIX
    from sare.locking import hold

    if not train_dir.exists():
        return
    with hold(train_dir, "training"):
        gone = train_dir.with_name(f".{train_dir.name}.forced.{uuid.uuid4().hex}{TMP_SUFFIX}")
        os.replace(train_dir, gone)
        shutil.rmtree(gone, ignore_errors=True)


def run(
    recipe_path: str | Path,
    overrides: Sequence[str] = (),
    multi: Sequence[str] = (),
    dry_run: bool = False,
    jobs: int | None = None,
    *,
    plugins: Plugins,
    forced: Sequence[str] | None = None,
    smoke: bool = False,
) -> Path:
    """Run (or with ``dry_run`` only list and validate) every point of a recipe with ``plugins``;
    returns the sweep dir. Jobs a launcher sends to other processes load the same entry points
    and ``plugins.plugins_dir`` there. ``forced`` (point labels; empty: every point) trains and
    evaluates those points again (:func:`force`); ``smoke``: with the smoke profile (:mod:`sare.smoke`).

    Raises :class:`SareError` after writing the table when some points failed.
    """
    recipe = load_recipe(recipe_path, with_profile(recipe_path, overrides, smoke, plugins.registry))
    points = expand(recipe, list(multi))
    validate(points, plugins.registry)
    workers = int(jobs if jobs is not None else recipe.run.jobs)
    launcher = _launcher(recipe, plugins.registry, workers)
    p = plan(recipe, points, plugins)
    if forced is not None and not dry_run:
        force(p, forced)
    print_plan(p)
    if dry_run:
        if forced is not None:
            forced_points(p, forced)
        return p.sweep_dir
    write_sweep_json(p, sweep_axes(recipe, list(multi)))
    for i, point in enumerate(points):
        p.point_dir(i).mkdir(parents=True, exist_ok=True)
        stages.write_resolved(point.recipe, p.point_dir(i), plugins.registry)
    progress = workers == 1 or launcher.own_output
    failures: list[JobResult] = []
    if "data" in p.stages:
        run_data(p, plugins)
    if "train" in p.stages:
        failures += [r for r in launcher.launch(train_jobs(p, plugins, progress)) if not r.ok]
    if "eval" in p.stages:
        todo, missing = eval_jobs(p, plugins, progress)
        failures += missing + [r for r in launcher.launch(todo) if not r.ok]
        publish_evaluations(p)
    finish(p, failures)
    return p.sweep_dir


def with_profile(recipe_path: str | Path, overrides: Sequence[str], smoke: bool, registry: Registry) -> list[str]:
    """The command line's overrides, after the smoke profile's when ``smoke`` (they win)."""
    if not smoke:
        return list(overrides)
    from sare import smoke as profile

    settings, folders = profile.overrides(load_recipe(recipe_path, list(overrides)), registry)
    return [*settings, *overrides, *folders]


def finish(p: Plan, failures: list[JobResult]) -> None:
    """Write and print the sweep table; raise one line naming the failed points, if any."""
    from sare.report import build_report, print_table

    if any((p.point_dir(i) / "summary.json").is_file() for i in range(len(p.points))):
        build_report(p.sweep_dir)
        print_table(p.sweep_dir)
    if failures:
        first = failures[0]
        raise SareError(
            f"{len(failures)} job(s) failed ({', '.join(f.label for f in failures)}); first, {first.label} ({first.stage}): "
            f"{first.error} (details in {first.directory}); rerun the same command to retry"
        )
