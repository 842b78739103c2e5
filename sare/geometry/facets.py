"""How jagged a triangle mesh is, face by face: its facet roughness and its angle defect.

Breaking Bad simulates its fractures on a tetrahedral mesh, so a fracture surface follows tet
faces: neighbouring fracture faces turn 25-36 degrees against each other, where the tessellated
outer surface of the same pieces turns 2-7 degrees (the real dev pieces, docs/results/real).
A coarsely tessellated cylinder (a bottle's neck) turns as sharply but about one axis only, so
its vertices keep no angle defect (no Gaussian curvature), where tet faces turning every way
leave 10-20 degrees at a vertex. The measures need faces; point clouds have none. Generated
Voronoi cuts are smooth and show neither.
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
    return np.degrees(_ring_mean(mesh, total / np.maximum(count, 1.0), rings))


def facet_defect(vertices: np.ndarray, faces: np.ndarray, rings: int = 2) -> np.ndarray:
    """(F,) degrees: per face, the mean absolute angle defect of its three vertices (2 pi minus
    the angles meeting there; pi minus them on an open border, where a straight border turns
    nowhere), then averaged ``rings`` times over each face and its neighbours."""
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    defect = mesh.vertex_defects.copy()
    border = mesh.edges_sorted[trimesh.grouping.group_rows(mesh.edges_sorted, require_count=1)]
    defect[np.unique(border)] -= np.pi
    return np.degrees(_ring_mean(mesh, np.abs(defect)[mesh.faces].mean(1), rings))


def _ring_mean(mesh: trimesh.Trimesh, values: np.ndarray, rings: int) -> np.ndarray:
    """``values`` per face averaged ``rings`` times over each face and its edge neighbours."""
    n = len(mesh.faces)
    adjacency = mesh.face_adjacency
    rows = np.concatenate([adjacency[:, 0], adjacency[:, 1], np.arange(n)])
    cols = np.concatenate([adjacency[:, 1], adjacency[:, 0], np.arange(n)])
    ring = sparse.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n))
    degree = np.asarray(ring.sum(1)).ravel()
    for _ in range(rings):
        values = (ring @ values) / degree
    return values
