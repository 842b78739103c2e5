"""Facet roughness of a triangle mesh: how sharply neighbouring faces turn against each other.

Breaking Bad simulates its fractures on a tetrahedral mesh, so a fracture surface follows tet
faces: neighbouring fracture faces turn 25-36 degrees against each other, where the tessellated
outer surface of the same pieces turns 2-7 degrees (the real dev pieces, docs/results/real). The
measure needs faces; point clouds have none. Generated Voronoi cuts are smooth and do not show it.
"""

from __future__ import annotations

import numpy as np
import trimesh
from scipy import sparse


def facet_roughness(vertices: np.ndarray, faces: np.ndarray, rings: int = 2) -> np.ndarray:
    """(F,) degrees: per face, the mean angle to its edge neighbours, then averaged ``rings`` times
    over each face and its neighbours (a single sharp crease between two smooth surfaces fades,
    a surface of many turning facets stays high)."""
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    n = len(mesh.faces)
    adjacency, angles = mesh.face_adjacency, mesh.face_adjacency_angles
    total, count = np.zeros(n), np.zeros(n)
    for side in (0, 1):
        np.add.at(total, adjacency[:, side], angles)
        np.add.at(count, adjacency[:, side], 1.0)
    rough = total / np.maximum(count, 1.0)
    rows = np.concatenate([adjacency[:, 0], adjacency[:, 1], np.arange(n)])
    cols = np.concatenate([adjacency[:, 1], adjacency[:, 0], np.arange(n)])
    ring = sparse.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n))
    degree = np.asarray(ring.sum(1)).ravel()
    for _ in range(rings):
        rough = (ring @ rough) / degree
    return np.degrees(rough)
