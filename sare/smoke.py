"""The smoke profile, ``sare run RECIPE --smoke``: every point of a recipe run end to end in
seconds (a few objects, a few steps, small models, no regrouping), to check that a recipe, or a plugin named in
it, works before the real budget is spent. Its numbers mean nothing.

The profile is a list of overrides put before the command line's own (which win, and the sweep's
axes win over both). It writes under ``<run.out>/smoke`` and generates its data under
``<run.out>/smoke/data/<data.root>``, so a smoke run never touches a real run's data or checkpoints;
a recipe that reads data it did not generate (``data.generate: null``) gets a small generated set.
"""

from __future__ import annotations

import json
from pathlib import PurePosixPath
from typing import Any

from omegaconf import DictConfig, OmegaConf

from sare.recipe_slots import BY_KEY
from sare.registry import Registry

#: the recipe keys the profile sets (stated in the README)
SETTINGS: dict[str, Any] = {
    "data.generate": {"objects": 4, "pieces": "2-3", "fractures": 1},
    "data.max_train_objects": 4,
    "data.max_eval_objects": 2,
    "data.queries": 64,
    "data.dense_per_query": 2,
    "train.max_steps": 2,
    "train.batch_size": 2,
    "train.accumulate": 1,
    "train.val_every": None,
    "eval.batch_size": 2,
    "eval.points": 500,
    "eval.workers": 1,
    "eval.gallery": 0,
    "run.threads": 1,
}

#: component parameters the profile sets where the recipe's component takes them
COMPONENT_SETTINGS: dict[str, dict[str, Any]] = {
    # no pretrained weights to download; the bundled recipes' small widths (sare_gen's 1024-wide
    # encoder would take most of a smoke run), the backbone's depth kept (model.head_layer sweeps it)
    "model.encoder": {"checkpoint": None, "frozen": False, "width": 64, "heads": 4, "num_layers": 1},
    "model.backbone": {"width": 64, "heads": 4},
    "model.surface_head": {"points": 200, "steps": 20},
    "eval.sampler": {"steps": 2},
    "eval.refine_sampler": {"steps": 2},
    "eval.registrar": {"regroup": 0, "random_rotations": 8, "twists": 8, "region_rotations": 50, "starts": 1, "searches": 1},
}

#: the folder under ``run.out`` a smoke run writes in
FOLDER = "smoke"


def overrides(recipe: DictConfig, registry: Registry) -> tuple[list[str], list[str]]:
    """The profile's overrides for ``recipe`` (loaded with the command line's overrides): the
    settings (the command line's overrides win over them) and the folders (``run.out`` and
    ``data.root`` moved under ``<run.out>/smoke``: applied after the command line's)."""
    raw = OmegaConf.to_container(recipe, resolve=False)
    out_dir = f"{raw['run']['out']}/{FOLDER}"
    root = PurePosixPath(str(raw["data"]["root"]))
    settings = dict(SETTINGS)
    for key, params in COMPONENT_SETTINGS.items():
        node = OmegaConf.select(recipe, key)
        if node is None:
            continue
        slot = BY_KEY[key]
        taken = registry.resolve(slot.kind, node, key, slot.runtime).params
        settings.update({f"{key}.{name}": value for name, value in params.items() if name in taken})
    folders = {"run.out": out_dir, "data.root": f"{out_dir}/data/{root.relative_to(root.anchor) if root.anchor else root}"}
    return _items(settings), _items(folders)


def _items(values: dict[str, Any]) -> list[str]:
    return [f"{key}={json.dumps(value)}" for key, value in values.items()]
