"""The stages of a run — data, train, eval — each a function of a resolved recipe and a directory.

Each stage is idempotent: it returns at once when its completion marker exists, so a rerun of
an interrupted run (or sweep) redoes only what is unfinished.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import socket
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf

from sare import __version__
from sare.bounds import parse_pieces
from sare.data.dataset import FragmentDataset, PrepConfig
from sare.data.preprocess import AXES, CANONICAL
from sare.errors import ConfigError, SareError
from sare.locking import hold
from sare.model.build import build_model, head_nodes
from sare.paths import check_out_dir
from sare.plugins import Plugins, default_plugins
from sare.registry import Registry
from sare.train.checkpoint import atomic_write_text, read_weights, recover_training
from sare.train.settings import TrainSettings, weight_settings
from sare.train.trainer import Trainer, seed_everything
from sare.train.validation import Validator

TRAIN_KEYS = ("data", "model", "train")


def set_threads(threads: int | None) -> None:
    if threads:
        torch.set_num_threads(int(threads))


def pick_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise SareError(f"run.device={name} but CUDA is not available; use run.device=cpu or auto")
    return torch.device(name)


def container(node: Any) -> Any:
    return OmegaConf.to_container(node, resolve=True) if isinstance(node, DictConfig) else node


def train_key(recipe: DictConfig, registry: Registry | None = None) -> str:
    """Hash of everything that determines a checkpoint (eval settings excluded). Component nodes
    are completed with their constructors' defaults first, so ``{name: area}`` and
    ``{name: area, min_per_part: 20}`` train the same checkpoint."""
    registry = registry or default_plugins().registry
    parts = {k: container(recipe[k]) for k in TRAIN_KEYS}
    parts["data"].pop("max_eval_objects", None)
    parts["train"] = weight_settings(parts["train"])
    parts["seed"] = int(recipe.run.seed)
    heads = []
    for key, (kind, node) in component_nodes(recipe).items():
        if not key.startswith(("data.", "model.")):
            continue
        full = complete_node(kind, node, registry, key)
        if kind == "head":
            heads.append(full)
            continue
        section, *path = key.split(".")
        target = parts[section]
        for part in path[:-1]:
            target = target[part]
        target[path[-1]] = full
    parts["model"]["heads"] = heads
    return hashlib.sha1(json.dumps(parts, sort_keys=True).encode()).hexdigest()[:10]


#: constructor arguments that the framework supplies, not the recipe node
RUNTIME_ARGS = {"head": ("width",), "reader": ("root", "split", "path")}


def complete_node(kind: str, node: Any, registry: Registry, key: str) -> dict[str, Any]:
    """The node with every constructor parameter filled in (defaults included)."""
    from sare.registry import validate_params

    plain = container(node)
    params = {"name": plain} if isinstance(plain, str) else dict(plain)
    name = params.pop("name", None)
    if not isinstance(name, str):
        raise SareError(f"'{key}' needs a 'name' naming a registered {kind} (see `sare plugins`).")
    factory = registry.get(kind, name, key=f"{key}.name").load()
    return {"name": name, **validate_params(factory, params, key, exclude=RUNTIME_ARGS.get(kind, ()))}


def component_nodes(recipe: DictConfig) -> dict[str, tuple[str, Any]]:
    """Every component a recipe names: recipe key -> (kind, node)."""
    nodes: dict[str, tuple[str, Any]] = {
        "data.reader": ("reader", recipe.data.reader),
        "data.allocator": ("allocator", recipe.data.allocator),
        "model.encoder": ("encoder", recipe.model.encoder),
        "model.backbone": ("backbone", recipe.model.backbone),
        "eval.sampler": ("sampler", recipe.eval.sampler),
    }
    if recipe.data.generate is not None:
        nodes["data.generate.fracturer"] = ("fracturer", recipe.data.generate.fracturer)
    for i, node in enumerate(head_nodes(container(recipe.model.heads))):
        nodes[f"model.heads.{i}"] = ("head", node)
    if recipe.eval.refine:
        nodes["eval.refine_sampler"] = ("sampler", recipe.eval.refine_sampler)
        nodes["eval.verifier"] = ("verifier", recipe.eval.verifier)
    if recipe.eval.allocator is not None:
        nodes["eval.allocator"] = ("allocator", recipe.eval.allocator)
    if recipe.eval.registrar is not None:
        nodes["eval.registrar"] = ("registrar", recipe.eval.registrar)
    for i, node in enumerate(recipe.train.loggers):
        nodes[f"train.loggers.{i}"] = ("logger", node)
    return nodes


def resolution(recipe: DictConfig, registry: Registry) -> dict[str, dict[str, str]]:
    """Recipe key -> the implementation and distribution each component name resolved to."""
    out = {}
    for key, (kind, node) in component_nodes(recipe).items():
        plain = container(node)
        name = plain if isinstance(plain, str) else plain.get("name")
        entry = registry.get(kind, str(name), key=f"{key}.name")
        out[key] = {"kind": kind, "name": entry.name, "implementation": entry.implementation, "provider": entry.provider, "version": entry.version}
    return out


def write_resolved(recipe: DictConfig, directory: Path, registry: Registry) -> None:
    doc = {"sare_version": __version__, "recipe": container(recipe), "components": resolution(recipe, registry)}
    atomic_write_text(directory / "resolved.yaml", OmegaConf.to_yaml(OmegaConf.create(doc)))


# -- data ------------------------------------------------------------------------------------
def data_stage(recipe: DictConfig, plugins: Plugins | None = None) -> Path:
    """Generate (or complete) ``data.generate``'s dataset under ``data.root``, holding the root's lock
    (a second run waits, then finds it done). A root sare did not generate (``data_split/`` but no
    ``meta.json``, e.g. Breaking Bad) is used as it is; a generated one must match ``data.generate``."""
    root = Path(recipe.data.root)
    gen = recipe.data.generate
    if (root / "data_split").is_dir() and (gen is None or not (root / "meta.json").is_file()):
        return root
    if gen is None:
        raise SareError(f"data.root {root} has no data_split/ folder; point data.root at a Breaking Bad layout or set data.generate")
    from sare.data.generate import OtherSettingsError, generate_dataset

    check_out_dir(root, "data.root")
    lo, hi = parse_pieces(str(gen.pieces))  # checked by the recipe schema
    with hold(root, "data root"):
        try:
            generate_dataset(
                root, objects=int(gen.objects), pieces=(lo, hi), fractures=int(gen.fractures), seed=int(gen.seed),
                subset=str(gen.subset), fracturer=container(gen.fracturer), meshes=[str(m) for m in gen.meshes or ()], shapes=container(gen.shapes),
                plugins_dir=plugins.plugins_dir if plugins else None,
            )
        except OtherSettingsError as exc:
            raise SareError(f"data.root {root} was generated with other settings than data.generate ({exc.differences}); set data.generate "
                            "to them, use a new data.root, or set data.generate: null to use the data as it is") from None
    return root


def make_dataset(recipe: DictConfig, registry: Registry, split: str, train: bool, queries: int | None = None, allocator: Any = None,
                 limit: int | None = None, root: str | None = None) -> FragmentDataset:
    d = recipe.data
    if str(d.canonical) not in CANONICAL:
        raise ConfigError(f"data.canonical: '{d.canonical}' is not one of {', '.join(CANONICAL)}")
    if d.random_rotation_axis not in (None, *AXES):
        raise ConfigError(f"data.random_rotation_axis: '{d.random_rotation_axis}' is not one of {', '.join(AXES)} (or null for any rotation)")
    reader_node = {**container(d.reader), "root": str(root or d.root), "split": split}
    reader = registry.build("reader", reader_node, key="data.reader")
    alloc = registry.build("allocator", allocator if allocator is not None else d.allocator, key="data.allocator")
    prep = PrepConfig(int(queries or d.queries), int(d.dense_per_query), int(d.min_dense), d.frac_tau, int(d.contact_min_queries), int(d.max_parts),
                      eval_points=0 if train else int(recipe.eval.points))
    limit = limit or (d.max_train_objects if train else d.max_eval_objects)
    dataset = FragmentDataset(reader, alloc, prep, seed=int(recipe.run.seed), train=train, global_rotation=bool(d.random_rotation), limit=limit, canonical=str(d.canonical),
                               part_rotation=bool(d.part_rotation), rotation_axis=d.random_rotation_axis, known_prob=float(d.known_prob) if train else 0.0)
    dataset.warm()
    return dataset


# -- train -----------------------------------------------------------------------------------
def model_meta(recipe: DictConfig) -> dict[str, Any]:
    """What a checkpoint needs to rebuild its model and preprocess inputs like its training data."""
    d = recipe.data
    return {
        "model": container(recipe.model),
        "timestep": str(recipe.train.timestep),
        "data": {"queries": int(d.queries), "dense_per_query": int(d.dense_per_query), "min_dense": int(d.min_dense),
                 "allocator": container(d.allocator), "max_parts": int(d.max_parts), "frac_tau": d.frac_tau,
                 "contact_min_queries": int(d.contact_min_queries), "canonical": str(d.canonical),
                 "part_rotation": bool(d.part_rotation)},
        "sampler": container(recipe.eval.sampler),
        # how the checkpoint is evaluated, so `sare assemble` infers the same way by default
        "registrar": container(recipe.eval.registrar),
        "verifier": container(recipe.eval.verifier),
        "refine_sampler": container(recipe.eval.refine_sampler),
        "sare_version": __version__,
    }


def train_stage(recipe: DictConfig, train_dir: Path, plugins: Plugins | None = None, progress: bool = True) -> Path:
    """Train (or resume) the checkpoint of this recipe in ``train_dir``; returns the weights path.

    One process trains a directory at a time (its lock): a second run of the same train key waits,
    then finds the training done (or resumes it, if the first was killed). DDP workers run under
    their launcher's lock (under ``torchrun``, nothing is locked)."""
    final = train_dir / "model.safetensors"
    if (train_dir / "train_done.json").is_file() and final.is_file():
        return final
    plugins = plugins or default_plugins()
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
    trainer = Trainer(model, dataset, settings, train_dir, model_meta(recipe), device, int(recipe.run.seed), progress, loggers, validator)
    return trainer.run(resume=True)


def make_validator(recipe: DictConfig, registry: Registry, directory: Path) -> Validator:
    """Validation during training: the first ``train.val_objects`` of ``train.val_split``, evaluated
    as the eval stage would (sampler, protocol, test-time queries and allocator, precision)."""
    t, e = recipe.train, recipe.eval
    dataset = make_dataset(recipe, registry, str(t.val_split), train=False, queries=e.queries, allocator=e.allocator, limit=int(t.val_objects))
    sampler = registry.build("sampler", e.sampler, key="eval.sampler")
    return Validator(dataset, sampler, directory, protocol=str(e.protocol), batch_size=int(e.batch_size), seed=int(recipe.run.seed), precision=str(e.precision))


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
        train_stage(OmegaConf.create(recipe_yaml), Path(train_dir), default_plugins(plugins_dir), progress and rank == 0)
    finally:
        if torch.distributed.is_initialized():
            torch.distributed.destroy_process_group()


def load_checkpoint(path: Path, registry: Registry, device: torch.device | str = "cpu") -> tuple[torch.nn.Module, dict[str, Any]]:
    """Rebuild a model from ``model.safetensors`` (architecture from its metadata)."""
    state, meta = read_weights(Path(path))
    model = build_model(meta["model"], registry, timestep=meta.get("timestep", "uniform"))
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        first = str(exc).splitlines()[1].strip() if len(str(exc).splitlines()) > 1 else str(exc)
        raise SareError(f"{path}: weights do not match the architecture in its metadata ({first})") from None
    return model.to(device).eval(), meta


# -- eval ------------------------------------------------------------------------------------
def eval_stage(recipe: DictConfig, out_dir: Path, checkpoint: Path, plugins: Plugins | None = None, progress: bool = True) -> dict[str, Any]:
    """Evaluate ``checkpoint`` on ``eval.split``; idempotent (``eval_done.json`` marks completion)."""
    from sare.eval.evaluator import Refiner, evaluate

    if eval_done(recipe, out_dir):
        return json.loads((out_dir / "summary.json").read_text())
    registry = (plugins or default_plugins()).registry
    out_dir.mkdir(parents=True, exist_ok=True)
    write_resolved(recipe, out_dir, registry)
    set_threads(recipe.run.threads)
    device = pick_device(str(recipe.run.device))
    model, _ = load_checkpoint(checkpoint, registry, device)
    e = recipe.eval
    dataset = make_dataset(recipe, registry, str(e.split), train=False, queries=e.queries, allocator=e.allocator, root=e.root)
    sampler = registry.build("sampler", e.sampler, key="eval.sampler")
    refiner = None
    if e.refine:
        refiner = Refiner(registry.build("verifier", e.verifier, key="eval.verifier"), registry.build("sampler", e.refine_sampler, key="eval.refine_sampler"))
    registrar = registry.build("registrar", e.registrar, key="eval.registrar") if e.registrar is not None else None
    subset = container(recipe.data.reader).get("subset")
    summary = evaluate(model, dataset, sampler, out_dir, protocol=str(e.protocol), buckets=[tuple(b) for b in container(e.buckets)],
                       samples=int(e.samples), refiner=refiner, batch_size=int(e.batch_size), seed=int(recipe.run.seed),
                       device=device, subset=subset, progress=progress, gallery=int(e.gallery), registrar=registrar,
                       registrar_labels=str(e.registrar_labels), precision=str(e.precision))
    _link(checkpoint, out_dir / "model.safetensors")
    atomic_write_text(out_dir / "eval_done.json", json.dumps({"checkpoint": str(checkpoint), "fingerprint": fingerprint(recipe)}) + "\n")
    return summary


def fingerprint(recipe: DictConfig) -> str:
    """Hash of what an evaluation's numbers depend on (data, model, training, eval, seed)."""
    parts = {k: container(recipe[k]) for k in (*TRAIN_KEYS, "eval")}
    parts["seed"] = int(recipe.run.seed)
    return hashlib.sha1(json.dumps(parts, sort_keys=True, default=str).encode()).hexdigest()[:10]


def eval_done(recipe: DictConfig, out_dir: Path) -> bool:
    """Whether ``out_dir`` holds a finished evaluation of exactly this recipe (a point whose
    recipe has changed since, e.g. an edited recipe file, is evaluated again)."""
    done = out_dir / "eval_done.json"
    if not (done.is_file() and (out_dir / "summary.json").is_file()):
        return False
    try:
        return json.loads(done.read_text()).get("fingerprint") == fingerprint(recipe)
    except (json.JSONDecodeError, AttributeError):
        return False


def _link(src: Path, dst: Path) -> None:
    """Make the evaluated checkpoint reachable from the point dir (hard link, else a copy)."""
    if dst.exists():
        dst.unlink()
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)
