"""The recipe's component slots: which key holds which component kind, and which constructor
arguments the stage supplies (they are not recipe keys), as declared by the kinds table
(:data:`sare.kinds.KINDS`).

The recipe loader opens these keys and merges them by one rule (:func:`sare.config.assign`), the
registry resolves them (:meth:`sare.registry.Registry.resolve`), and validation, the train key,
the eval fingerprint and ``resolved.yaml`` all walk the same table (:func:`recipe_nodes`).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from omegaconf import DictConfig, ListConfig, OmegaConf

from sare.kinds import KINDS, Slot

#: every recipe key that holds a component, from the kinds table (:data:`sare.kinds.KINDS`)
SLOTS: tuple[Slot, ...] = tuple(replace(slot, kind=kind.name) for kind in KINDS for slot in kind.slots)

BY_KEY: dict[str, Slot] = {s.key: s for s in SLOTS}


def node_name(node: Any) -> str | None:
    """The ``name`` of a component node (a bare string is a node with that name)."""
    if isinstance(node, str):
        return node
    if isinstance(node, (dict, DictConfig)):
        name = node.get("name")
        return name if isinstance(name, str) else None
    return None


def plain(node: Any) -> Any:
    """A node as plain Python (interpolations resolved); a bare name becomes ``{name: ...}``."""
    if isinstance(node, (DictConfig, ListConfig)):
        node = OmegaConf.to_container(node, resolve=True)
    return {"name": node} if isinstance(node, str) else node


def recipe_nodes(recipe: DictConfig) -> dict[str, tuple[Slot, dict[str, Any]]]:
    """Every component node the recipe uses: dotted key (``model.heads.0``) -> (slot, plain node)."""
    out: dict[str, tuple[Slot, dict[str, Any]]] = {}
    for slot in SLOTS:
        if not slot.used(recipe):
            continue
        value = OmegaConf.select(recipe, slot.key)
        if slot.many:
            for i, item in enumerate(plain(value) or []):
                out[f"{slot.key}.{i}"] = (slot, plain(item))
        elif value is not None:
            out[slot.key] = (slot, plain(value))
    return out


def head_nodes(heads: list[Any] | None) -> list[dict[str, Any]]:
    """``[fracture, {name: contact, weight: 0.1}]`` -> component nodes."""
    return [{"name": item} if isinstance(item, str) else dict(item) for item in heads or []]
