"""Helpers shared by the readers: part-count filtering and identity poses."""

from __future__ import annotations

import warnings
from collections.abc import Iterable

import numpy as np


def check_range(min_parts: int, max_parts: int) -> None:
    if not 1 <= min_parts <= max_parts:
        raise ValueError(f"need 1 <= min_parts <= max_parts, got {min_parts} and {max_parts}")


def filter_parts(counts: Iterable[tuple[str, int]], min_parts: int, max_parts: int, source: str) -> tuple[list[str], list[str]]:
    """Split items into (kept, skipped) by part count; warn once naming the skipped ones."""
    kept, skipped = [], []
    for item, n in counts:
        (kept if min_parts <= n <= max_parts else skipped).append(item)
    if skipped:
        shown = ", ".join(skipped[:5]) + (f" and {len(skipped) - 5} more" if len(skipped) > 5 else "")
        warnings.warn(
            f"{source}: skipped {len(skipped)} fracture(s) outside {min_parts}-{max_parts} parts: {shown}",
            stacklevel=3,
        )
    return kept, skipped


def identity_poses(k: int) -> np.ndarray:
    return np.repeat(np.eye(4)[None], k, axis=0)
