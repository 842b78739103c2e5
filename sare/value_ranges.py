"""Range constraints on recipe fields, declared in the schema dataclasses and checked by key.

    queries: int = bounded(5120, ge=1)
    name: str = folder_name("run")
    pieces: str = pieces_range("2-5")

:func:`check_bounds` walks a resolved recipe (plain containers) along its schema and raises one
:class:`~sare.errors.ConfigError` naming the first key out of range. Types are OmegaConf's job;
these constraints only judge values of the right type.
"""

from __future__ import annotations

import dataclasses
import math
import re
import typing
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from sare.errors import ConfigError


@dataclass(frozen=True)
class Bounds:
    """Numeric limits; NaN and infinities fail every bound."""

    ge: float | None = None
    gt: float | None = None
    le: float | None = None

    def problem(self, value: Any) -> str | None:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return None
        if isinstance(value, float) and not math.isfinite(value):
            return "must be a finite number"
        checks = ((self.ge, ">=", lambda b: value >= b), (self.gt, ">", lambda b: value > b), (self.le, "<=", lambda b: value <= b))
        for bound, op, holds in checks:
            if bound is not None and not holds(bound):
                return f"must be {op} {bound:g}"
        return None


@dataclass(frozen=True)
class FolderName:
    """A single folder name: no path separators, not ``.`` or ``..`` (so it cannot leave its parent)."""

    def problem(self, value: Any) -> str | None:
        return folder_name_problem(value) if isinstance(value, str) else None


def folder_name_problem(value: str) -> str | None:
    """Why ``value`` is not a plain folder name, or None."""
    if not value or "/" in value or "\\" in value or value in (".", ".."):
        return "must be a plain folder name (no '/', not '.' or '..')"
    return None


@dataclass(frozen=True)
class PiecesRange:
    """A pieces-per-fracture range ``"A-B"`` (or one count) with ``2 <= A <= B``."""

    def problem(self, value: Any) -> str | None:
        try:
            parse_pieces(str(value))
        except ValueError as exc:
            return str(exc)
        return None


def parse_pieces(text: str) -> tuple[int, int]:
    """``"2-5"`` -> ``(2, 5)``, ``"3"`` -> ``(3, 3)``; ValueError saying what is wrong otherwise."""
    match = re.fullmatch(r"\s*(\d+)\s*(?:-\s*(\d+))?\s*", text)
    if not match:
        raise ValueError("must look like A-B (e.g. 2-20) or one count")
    lo, hi = int(match.group(1)), int(match.group(2) or match.group(1))
    if not 2 <= lo <= hi:
        raise ValueError("must satisfy 2 <= A <= B")
    return lo, hi


def bounded(default: Any, *, ge: float | None = None, gt: float | None = None, le: float | None = None) -> Any:
    """A dataclass field with numeric limits (``None`` values are always allowed)."""
    return dataclasses.field(default=default, metadata={"constraint": Bounds(ge, gt, le)})


def folder_name(default: str) -> Any:
    """A dataclass field holding one folder name."""
    return dataclasses.field(default=default, metadata={"constraint": FolderName()})


def pieces_range(default: str) -> Any:
    """A dataclass field holding a pieces range (:func:`parse_pieces`)."""
    return dataclasses.field(default=default, metadata={"constraint": PiecesRange()})


def check_bounds(values: Mapping[str, Any], schema: type, origin: str, prefix: str = "") -> None:
    """Raise :class:`ConfigError` for the first value in ``values`` that breaks its field's constraint."""
    hints = typing.get_type_hints(schema)
    for f in dataclasses.fields(schema):
        if f.name not in values:
            continue
        value, key = values[f.name], f"{prefix}{f.name}"
        constraint = f.metadata.get("constraint")
        problem = constraint.problem(value) if constraint is not None and value is not None else None
        if problem:
            raise ConfigError(f"{origin}: '{key}' {problem}, got {value!r}")
        sub = _dataclass_in(hints[f.name])
        if sub is not None and isinstance(value, Mapping):
            check_bounds(value, sub, origin, f"{key}.")


def _dataclass_in(hint: Any) -> type | None:
    """The dataclass in ``X`` or ``X | None``, if any."""
    for candidate in (hint, *typing.get_args(hint)):
        if dataclasses.is_dataclass(candidate) and isinstance(candidate, type):
            return candidate
    return None
