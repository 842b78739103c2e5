"""Split a fragment's dense surface samples into smooth patches separated by creases.

A fracture region with K >= 3 holds one facet per neighbour; facets (and the outer surface) meet
at creases. Samples are linked to their nearest neighbours when their normals differ by less
than the crease angle; the connected components of that graph are the patches. Works on any
oriented samples (meshes or point clouds); scipy's csgraph does the component labelling.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree


def point_spacing(tree: cKDTree, points: np.ndarray) -> float:
    """Median distance from a sample to its nearest other sample."""
    d, _ = tree.query(points, k=2)
    return float(np.median(d[:, 1]))


def smooth_patches(
    points: np.ndarray, normals: np.ndarray, tree: cKDTree, spacing: float, crease_deg: float, neighbours: int, min_points: int
) -> list[np.ndarray]:
    """Index arrays of the smooth patches with at least ``min_points`` samples, largest first."""
    n = len(points)
    k = min(neighbours + 1, n)
    dist, idx = tree.query(points, k=k)
    rows = np.repeat(np.arange(n), k - 1)
    cols, dist = idx[:, 1:].ravel(), dist[:, 1:].ravel()
    cos = np.einsum("ij,ij->i", normals[rows], normals[cols])
    keep = (cos > np.cos(np.radians(crease_deg))) & (dist < 4 * spacing)
    graph = coo_matrix((np.ones(int(keep.sum())), (rows[keep], cols[keep])), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    sizes = np.bincount(labels)
    order = np.argsort(-sizes)
    return [np.flatnonzero(labels == c) for c in order if sizes[c] >= min_points]
