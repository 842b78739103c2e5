"""The stages of a run — data, train, eval — each a function of a resolved recipe and a directory.

Each stage is idempotent: it returns at once when its completion marker exists, so a rerun of
an interrupted run (or sweep) redoes only what is unfinished.
"""

from __future__ import annotations

import filecmp
import hashlib
import json
import os
import shutil
import socket
import uuid
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf

from sare import __version__
from sare.atomic import TMP_SUFFIX, atomic_write_text
from sare.data.dataset import FragmentDataset, PrepConfig
from sare.data.preprocess import AXES, CANONICAL
from sare.errors import ConfigError, SareError
from sare.inference import Pipeline
from sare.locking import hold
from sare.model.build import build_model
from sare.model.checkpoint import checkpoint_meta, load_checkpoint
from sare.paths import check_out_dir
from sare.plugins import Plugins, load_plugins
from sare.recipe_slots import recipe_nodes
from sare.registry import Registry
from sare.settings import InferenceSettings, TrainSettings, weight_settings
from sare.train.checkpoint import recover_training
from sare.train.trainer import Trainer, seed_everything
from sare.train.validation import Validator
from sare.value_ranges import parse_pieces

TRAIN_KEYS = ("data", "model", "train")


def set_threads(threads: int | None) -> None:
    """Torch's intra-op threads from ``run.threads`` (:func:`sare.threads.choose`), said in the log."""
    from sare.threads import choose

    count, why = choose(threads)
    torch.set_num_threads(count)
    print(f"threads: {count} ({why})", flush=True)


def pick_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise SareError(f"run.device={name} but CUDA is not available; use run.device=cpu or auto")
    return torch.device(name)


def container(node: Any) -> Any:
    return OmegaConf.to_container(node, resolve=True) if isinstance(node, DictConfig) else node


def completed(recipe: DictConfig, registry: Registry) -> dict[str, Any]:
    """The recipe as plain data, every component node it uses completed with its constructor's
    defaults, so ``{name: area}`` and ``{name: area, min_per_part: 20}`` hash alike."""
    doc = container(recipe)
    for key, (slot, node) in recipe_nodes(recipe).items():
        *parents, leaf = key.split(".")
        target = doc
        for part in parents:
            target = target[int(part)] if isinstance(target, list) else target[part]
        full = registry.resolve(slot.kind, node, key, slot.runtime).node
        if isinstance(target, list):
            target[int(leaf)] = full
        else:
            target[leaf] = full
    return doc


def _digest(parts: dict[str, Any]) -> str:
    return hashlib.sha1(json.dumps(parts, sort_keys=True, default=str).encode()).hexdigest()[:10]


#: options added after checkpoints were trained with them off: left out of the key while unset,
#: so those checkpoints keep their keys
UNSET_NOT_HASHED = (("model", "head_time"), ("model", "surface_head"))
#: eval settings an evaluation's numbers do not depend on (how many processes compute them)
EVAL_NOT_HASHED = ("workers",)


#: component slots whose code a checkpoint does not depend on (how training is logged)
CODE_NOT_HASHED = ("run.", "train.loggers.")


def component_code(recipe: DictConfig, registry: Registry, sections: tuple[str, ...]) -> dict[str, dict[str, str]]:
    """Recipe key -> :func:`sare.provenance.code_identity` of each component under ``sections``:
    an upgraded or (in a source tree) edited component changes the keys that hash this."""
    from sare.provenance import code_identity

    return {key: code_identity(registry.resolve(slot.kind, node, key, slot.runtime).entry) for key, (slot, node) in recipe_nodes(recipe).items()
            if key.split(".")[0] in sections and not key.startswith(CODE_NOT_HASHED)}


def train_key(recipe: DictConfig, registry: Registry) -> str:
    """Hash of everything that determines a checkpoint (eval settings excluded), nodes completed,
    with the code of each component it uses (:func:`component_code`)."""
    doc = completed(recipe, registry)
    parts = {k: doc[k] for k in TRAIN_KEYS}
    parts["data"].pop("max_eval_objects", None)
    for section, key in UNSET_NOT_HASHED:
        if parts[section].get(key) is None:
            parts[section].pop(key, None)
    parts["train"] = weight_settings(parts["train"])
    parts["seed"] = int(recipe.run.seed)
    parts["code"] = component_code(recipe, registry, TRAIN_KEYS)
    return _digest(parts)


#: core modules of the inference path: an evaluation's numbers depend on their code as much as on
#: the components' (a finished evaluation is not reused after they change)
INFERENCE_MODULES = ("sare.inference", "sare.registrar_inputs", "sare.geometry.facets", "sare.eval.evaluator", "sare.eval.metrics")


def fingerprint(recipe: DictConfig, registry: Registry) -> str:
    """Hash of what an evaluation's numbers depend on (data, model, training, eval, seed, the code
    of every component and of the inference path), with the same completed nodes as :func:`train_key`."""
    from sare.provenance import source_digest

    doc = completed(recipe, registry)
    parts = {k: doc[k] for k in (*TRAIN_KEYS, "eval")}
    for key in EVAL_NOT_HASHED:
        parts["eval"].pop(key, None)
    parts["seed"] = int(recipe.run.seed)
    parts["code"] = component_code(recipe, registry, (*TRAIN_KEYS, "eval"))
    parts["inference"] = [source_digest(f"{m}:_") for m in INFERENCE_MODULES]
    return _digest(parts)


def surface_key(recipe: DictConfig, registry: Registry) -> str | None:
    """Hash of what the surface head's fit depends on (None without a surface head): the training
    data as the dataset serves it, the seed, the head's completed node, and the code of the data
    components, the head and the fitting (:mod:`sare.train.surface`, :mod:`sare.registrar_inputs`)."""
    if recipe.model.get("surface_head") is None:
        return None
    from sare.provenance import source_digest

    doc = completed(recipe, registry)
    data = dict(doc["data"])
    data.pop("max_eval_objects", None)
    code = component_code(recipe, registry, ("data", "model"))
    parts = {"data": data, "surface_head": doc["model"]["surface_head"], "seed": int(recipe.run.seed),
             "code": {k: v for k, v in code.items() if k.startswith("data.") or k == "model.surface_head"},
             "fitting": [source_digest(f"{m}:_") for m in ("sare.train.surface", "sare.registrar_inputs")]}
    return _digest(parts)


def surface_cache(recipe: DictConfig, registry: Registry, train_dir: Path) -> Path | None:
    """Where a sweep's training stores its surface head's fit for every training under the same
    ``run.out`` with the same :func:`surface_key` (``<run.out>/_surface/<key>.safetensors``);
    None for a training dir outside a sweep's ``<run.out>/_train/``."""
    key = surface_key(recipe, registry) if train_dir.parent.name == "_train" else None
    return None if key is None else train_dir.parent.parent / "_surface" / f"{key}.safetensors"


def resolution(recipe: DictConfig, registry: Registry) -> dict[str, dict[str, str]]:
    """Recipe key -> the implementation and distribution each component name resolved to."""
    out = {}
    for key, (slot, node) in recipe_nodes(recipe).items():
        entry = registry.resolve(slot.kind, node, key, slot.runtime).entry
        out[key] = {"kind": slot.kind, "name": entry.name, "implementation": entry.implementation, "provider": entry.provider, "version": entry.version}
    return out


def write_resolved(recipe: DictConfig, directory: Path, registry: Registry) -> None:
    doc = {"sare_version": __version__, "recipe": container(recipe), "components": resolution(recipe, registry)}
    atomic_write_text(directory / "resolved.yaml", OmegaConf.to_yaml(OmegaConf.create(doc)))


# -- data ------------------------------------------------------------------------------------
def data_stage(recipe: DictConfig, registry: Registry) -> Path:
    """Generate (or complete) ``data.generate``'s dataset under ``data.root``, holding the root's lock
    (a second run waits, then finds it done), with the fracturer ``registry`` resolves. Without
    ``data.generate`` the data is used as it is (the reader checks it); a root sare did not generate
    (``data_split/`` but no ``meta.json``, e.g. Breaking Bad) too; a generated one must match."""
    root = Path(recipe.data.root)
    gen = recipe.data.generate
    if gen is None or ((root / "data_split").is_dir() and not (root / "meta.json").is_file()):
        return root
    from sare.data.generate import OtherSettingsError, generate_dataset

    check_out_dir(root, "data.root")
    lo, hi = parse_pieces(str(gen.pieces))  # checked by the recipe schema
    with hold(root, "data root"):
        try:
            generate_dataset(
                root, objects=int(gen.objects), pieces=(lo, hi), fractures=int(gen.fractures), seed=int(gen.seed),
                subset=str(gen.subset), fracturer=container(gen.fracturer), meshes=[str(m) for m in gen.meshes or ()], shapes=container(gen.shapes),
                registry=registry,
            )
        except OtherSettingsError as exc:
            raise SareError(f"data.root {root} was generated with other settings than data.generate ({exc.differences}); set data.generate "
                            "to them, use a new data.root, or set data.generate: null to use the data as it is") from None
    return root


def make_dataset(recipe: DictConfig, registry: Registry, split: str, train: bool, queries: int | None = None, allocator: Any = None,
                 limit: int | None = None, root: str | None = None, max_parts: int | None = None) -> FragmentDataset:
    """``root``, ``max_parts``: the evaluation's own data root and largest fragment count, in
    place of ``data.root`` and ``data.max_parts`` (and the reader's ``max_parts``)."""
    d = recipe.data
    if str(d.canonical) not in CANONICAL:
        raise ConfigError(f"data.canonical: '{d.canonical}' is not one of {', '.join(CANONICAL)}")
    if d.random_rotation_axis not in (None, *AXES):
        raise ConfigError(f"data.random_rotation_axis: '{d.random_rotation_axis}' is not one of {', '.join(AXES)} (or null for any rotation)")
    if root is not None and not registry.resolve("reader", d.reader, "data.reader", ("root", "split")).accepts("root"):
        raise ConfigError(f"eval.root is set but reader '{container(d.reader)['name']}' reads no root; set eval.root: null and point data.reader at the data")
    reader_node = d.reader
    if max_parts is not None:
        if not registry.resolve("reader", d.reader, "data.reader", ("root", "split")).accepts("max_parts"):
            raise ConfigError(f"eval.max_parts is set but reader '{container(d.reader)['name']}' has no max_parts; set eval.max_parts: null")
        reader_node = {**container(d.reader), "max_parts": int(max_parts)}
    reader = registry.build("reader", reader_node, key="data.reader", root=str(root or d.root), split=split)
    alloc = registry.build("allocator", allocator if allocator is not None else d.allocator, key="data.allocator")
    prep = PrepConfig(int(queries or d.queries), int(d.dense_per_query), int(d.min_dense), d.frac_tau, int(d.contact_min_queries),
                      int(max_parts or d.max_parts), eval_points=0 if train else int(recipe.eval.points))
    limit = limit or (d.max_train_objects if train else d.max_eval_objects)
    dataset = FragmentDataset(reader, alloc, prep, seed=int(recipe.run.seed), train=train, global_rotation=bool(d.random_rotation), limit=limit, canonical=str(d.canonical),
                               part_rotation=bool(d.part_rotation), rotation_axis=d.random_rotation_axis, known_prob=float(d.known_prob) if train else 0.0)
    dataset.warm()
    return dataset


# -- train -----------------------------------------------------------------------------------
def train_stage(recipe: DictConfig, train_dir: Path, plugins: Plugins, progress: bool = True) -> Path:
    """Train (or resume) the checkpoint of this recipe in ``train_dir``; returns the weights path.

    One process trains a directory at a time (its lock): a second run of the same train key waits,
    then finds the training done (or resumes it, if the first was killed). DDP workers run under
    their launcher's lock (under ``torchrun``, nothing is locked)."""
    final = train_dir / "model.safetensors"
    if (train_dir / "train_done.json").is_file() and final.is_file():
        return final
    if "WORLD_SIZE" in os.environ:
        return _train(recipe, train_dir, plugins, progress)
    with hold(train_dir, "training"):
        if (train_dir / "train_done.json").is_file() and final.is_file():
            return final  # trained by the run that held the lock
        recover_training(train_dir / "checkpoint")
        return _train(recipe, train_dir, plugins, progress)


def _train(recipe: DictConfig, train_dir: Path, plugins: Plugins, progress: bool) -> Path:
    processes = int(recipe.run.train_processes)
    if processes > 1 and "WORLD_SIZE" not in os.environ:
        return _train_distributed(recipe, train_dir, plugins, processes, progress)
    registry = plugins.registry
    train_dir.mkdir(parents=True, exist_ok=True)
    write_resolved(recipe, train_dir, registry)
    seed_everything(int(recipe.run.seed))
    set_threads(recipe.run.threads)
    model = build_model(recipe.model, registry, timestep=str(recipe.train.timestep))
    dataset = make_dataset(recipe, registry, "train", train=True)
    settings = TrainSettings(**container(recipe.train))
    device = pick_device(str(recipe.run.device))
    if device.type == "cuda" and device.index is None and "LOCAL_RANK" in os.environ:
        device = torch.device("cuda", int(os.environ["LOCAL_RANK"]))  # one GPU per DDP worker
    loggers = [registry.build("logger", node, key=f"train.loggers.{i}") for i, node in enumerate(container(recipe.train.loggers))]
    validator = make_validator(recipe, registry, train_dir / "val") if settings.val_every and os.environ.get("RANK", "0") == "0" else None
    trainer = Trainer(model, dataset, settings, train_dir, checkpoint_meta(recipe), device, int(recipe.run.seed), progress, loggers, validator,
                      surface_cache=surface_cache(recipe, registry, train_dir))
    return trainer.run(resume=True)


def make_validator(recipe: DictConfig, registry: Registry, directory: Path) -> Validator:
    """Validation during training: the first ``train.val_objects`` of ``train.val_split``, evaluated
    as the eval stage would (sampler, protocol, test-time queries and allocator, precision)."""
    t, e = recipe.train, recipe.eval
    dataset = make_dataset(recipe, registry, str(t.val_split), train=False, queries=e.queries, allocator=e.allocator, limit=int(t.val_objects))
    flow = Pipeline(registry.build("sampler", e.sampler, key="eval.sampler"), precision=str(e.precision), structure_time=float(e.structure_time))
    return Validator(dataset, flow, directory, protocol=str(e.protocol), batch_size=int(e.batch_size), seed=int(recipe.run.seed))


def _train_distributed(recipe: DictConfig, train_dir: Path, plugins: Plugins, processes: int, progress: bool) -> Path:
    """Spawn ``processes`` DDP workers on this machine (the global batch is split between them,
    so the result matches one process up to float summation order) and wait for them."""
    import torch.multiprocessing as mp

    if int(recipe.train.batch_size) % processes:
        raise SareError(f"train.batch_size {int(recipe.train.batch_size)} is not divisible by run.train_processes {processes}")
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    text = OmegaConf.to_yaml(recipe, resolve=True)
    mp.start_processes(_train_worker, args=(processes, port, text, str(train_dir), plugins.plugins_dir, progress),
                       nprocs=processes, start_method="spawn")
    return train_dir / "model.safetensors"


def _train_worker(rank: int, world: int, port: int, recipe_yaml: str, train_dir: str, plugins_dir: str | None, progress: bool) -> None:
    os.environ.update({"WORLD_SIZE": str(world), "RANK": str(rank), "LOCAL_RANK": str(rank),
                       "MASTER_ADDR": "127.0.0.1", "MASTER_PORT": str(port)})
    try:
        train_stage(OmegaConf.create(recipe_yaml), Path(train_dir), load_plugins(plugins_dir), progress and rank == 0)
    finally:
        if torch.distributed.is_initialized():
            torch.distributed.destroy_process_group()


# -- eval ------------------------------------------------------------------------------------
def inference_settings(recipe: DictConfig) -> InferenceSettings:
    """The recipe's ``eval`` section, typed."""
    return InferenceSettings(**container(recipe.eval))


def eval_stage(recipe: DictConfig, out_dir: Path, checkpoint: Path, plugins: Plugins, progress: bool = True) -> dict[str, Any]:
    """Evaluate ``checkpoint`` on ``eval.split``; idempotent (``eval_done.json`` marks completion).
    One process evaluates a point dir at a time (its lock)."""
    registry = plugins.registry
    if eval_done(recipe, out_dir, registry):
        return json.loads((out_dir / "summary.json").read_text())
    with hold(out_dir, "evaluation"):  # a second run of this point waits, then reuses the result
        if eval_done(recipe, out_dir, registry):
            return json.loads((out_dir / "summary.json").read_text())
        return _evaluate(recipe, out_dir, checkpoint, plugins, progress)


def _evaluate(recipe: DictConfig, out_dir: Path, checkpoint: Path, plugins: Plugins, progress: bool) -> dict[str, Any]:
    from sare.eval.evaluator import evaluate

    registry = plugins.registry
    out_dir.mkdir(parents=True, exist_ok=True)
    write_resolved(recipe, out_dir, registry)
    set_threads(recipe.run.threads)
    device = pick_device(str(recipe.run.device))
    model, _ = load_checkpoint(checkpoint, registry, device)
    settings = inference_settings(recipe)
    if settings.max_parts is not None and settings.max_parts > int(model.max_parts):
        raise ConfigError(f"eval.max_parts: {settings.max_parts}, but {checkpoint} supports at most {model.max_parts} fragments (model.max_parts); "
                          f"set eval.max_parts <= {model.max_parts}, or train with model.max_parts >= {settings.max_parts}")
    dataset = make_dataset(recipe, registry, settings.split, train=False, queries=settings.queries, allocator=settings.allocator, root=settings.root,
                           max_parts=settings.max_parts)
    pipeline = Pipeline.from_settings(settings, registry, model)
    subset = container(recipe.data.reader).get("subset")
    summary = evaluate(model, dataset, pipeline, out_dir, protocol=settings.protocol, buckets=[tuple(b) for b in settings.buckets],
                       gallery=settings.gallery, batch_size=settings.batch_size, seed=int(recipe.run.seed), device=device, subset=subset,
                       progress=progress, progress_seconds=float(recipe.train.progress_seconds))
    _link(checkpoint, out_dir / "model.safetensors")
    atomic_write_text(out_dir / "eval_done.json", json.dumps({"checkpoint": str(checkpoint), "fingerprint": fingerprint(recipe, registry)}) + "\n")
    return summary


def eval_done(recipe: DictConfig, out_dir: Path, registry: Registry) -> bool:
    """Whether ``out_dir`` holds a finished evaluation of exactly this recipe (a point whose
    recipe has changed since, e.g. an edited recipe file, is evaluated again)."""
    done = out_dir / "eval_done.json"
    if not (done.is_file() and (out_dir / "summary.json").is_file()):
        return False
    try:
        record = json.loads(done.read_text())
        return record.get("fingerprint") == fingerprint(recipe, registry) and _same_checkpoint(record.get("checkpoint"), out_dir / "model.safetensors")
    except (json.JSONDecodeError, AttributeError):
        return False


def _same_checkpoint(trained: str | None, evaluated: Path) -> bool:
    """False when the checkpoint the evaluation read has been trained again since (``--force``):
    the point's link no longer matches it. A training dir since removed leaves the point done."""
    if not trained or not Path(trained).is_file() or not evaluated.is_file():
        return True
    return os.path.samefile(trained, evaluated) or filecmp.cmp(trained, evaluated, shallow=False)


def _link(src: Path, dst: Path) -> None:
    """Make the evaluated checkpoint reachable from the point dir (hard link, else a copy), made
    under a temporary name and renamed over ``dst``: concurrent runs finishing one point never
    see each other's half-done link."""
    tmp = dst.with_name(f".{dst.name}.{uuid.uuid4().hex}{TMP_SUFFIX}")
    try:
        try:
            os.link(src, tmp)
        except OSError:
            shutil.copy2(src, tmp)
        os.replace(tmp, dst)
    finally:
        tmp.unlink(missing_ok=True)
