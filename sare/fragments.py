"""In-memory fragment sets: what readers return and preprocessing consumes (numpy only)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class Fragment:
    """One fragment in its own frame: a mesh (``faces`` given) or a point cloud (``faces`` None)."""

    name: str
    vertices: np.ndarray  # (n, 3) float64
    faces: np.ndarray | None = None  # (m, 3) int64
    normals: np.ndarray | None = None  # (n, 3) per-vertex normals, used for point clouds

    @property
    def is_mesh(self) -> bool:
        return self.faces is not None and len(self.faces) > 0


@dataclass
class FragmentSet:
    """K fragments of one object.

    ``poses[i]`` (4x4) maps fragment i from its own frame into the assembled frame
    (``p_assembled = R p + t``); None when unknown (a user's scans).
    """

    name: str
    fragments: list[Fragment]
    poses: np.ndarray | None = None  # (K, 4, 4)
    meta: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.fragments)
