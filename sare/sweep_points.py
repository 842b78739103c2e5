"""A recipe's sweep points: the cartesian product of its ``sweep:`` axes and ``-m`` values
(:func:`sare.config.sweep_axes`), in key order, each a validated recipe with a label."""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Any

from omegaconf import DictConfig

from sare.config import assign_all, check_values, fresh_copy, sweep_axes


@dataclass
class SweepPoint:
    overrides: dict[str, Any]
    recipe: DictConfig

    @property
    def label(self) -> str:
        return point_label(self.overrides)


def format_value(value: Any) -> str:
    if isinstance(value, list):
        return "+".join(format_value(v) for v in value) or "none"
    if isinstance(value, dict):  # a component by its name; a plain section by what it sets
        return str(value["name"]) if "name" in value else "+".join(f"{k}={format_value(v)}" for k, v in value.items()) or "-"
    return str(value)


def point_label(overrides: dict[str, Any]) -> str:
    if not overrides:
        return "default"
    return ",".join(f"{k.split('.')[-1]}={format_value(v)}" for k, v in overrides.items()).replace("/", "_")


def expand(recipe: DictConfig, multi: list[str] | None = None) -> list[SweepPoint]:
    """The sweep points of a recipe; a recipe without a sweep is one point."""
    axes = sweep_axes(recipe, multi)
    points = []
    for combo in itertools.product(*axes.values()):
        overrides = dict(zip(axes.keys(), combo))
        node = fresh_copy(recipe, "sweep")
        assign_all(node, overrides, "sweep")
        node.sweep = {}
        check_values(node, f"sweep point {point_label(overrides)}")
        points.append(SweepPoint(overrides, node))
    return points
