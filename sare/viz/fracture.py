"""The fracture head's output as a point cloud: queries coloured by predicted fracture probability."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sare.atomic import atomic_write_bytes
from sare.viz.colors import probability_rgba


def write_fracture_ply(path: Path, points: np.ndarray, probability: np.ndarray) -> Path:
    """Binary PLY of ``points`` (n, 3) coloured by ``probability`` (n,) under the
    :data:`~sare.viz.colors.PROBABILITY_CMAP` map, with the value itself as the vertex property
    ``fracture_probability`` (threshold it in CloudCompare or MeshLab)."""
    import trimesh

    points = np.asarray(points, dtype=np.float64)
    probability = np.asarray(probability, dtype=np.float32).reshape(-1)  # as stored: colours match the property exactly
    if len(points) != len(probability):
        raise ValueError(f"{len(points)} points but {len(probability)} probabilities")
    cloud = trimesh.Trimesh(points, np.zeros((0, 3), dtype=np.int64), vertex_colors=probability_rgba(probability), process=False)
    cloud.vertex_attributes["fracture_probability"] = probability
    return atomic_write_bytes(path, cloud.export(file_type="ply", encoding="binary"))
