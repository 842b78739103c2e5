"""A conforming, refined triangulation of the Voronoi cells of seeds clipped to a box.

Cells come from ``scipy.spatial.Voronoi`` of the seeds plus their mirror images in the six box
faces, so every seed's cell is bounded by the box exactly. Each facet (a convex polygon) is
triangulated ONCE, with its edges split into pieces no longer than ``edge`` and interior lattice
points, and used by both cells it separates (reversed for one), so the cells stay watertight and
tile the box after any continuous warp of the shared points.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import Voronoi, cKDTree


class DegenerateCells(Exception):
    """The Voronoi diagram of these seeds is degenerate; draw other seeds."""


@dataclass
class CellComplex:
    """``points`` (n, 3); per cell: triangles (t, 3) into ``points``, outward, and for each
    triangle the index of the neighbouring seed across it (``box`` for the bounding box)."""

    points: np.ndarray
    triangles: list[np.ndarray]
    neighbours: list[np.ndarray]
    box: int = -1


class _Points:
    """Grow-only point store; edge subdivisions are shared between the facets of an edge."""

    def __init__(self, base: np.ndarray, edge: float):
        self.rows: list[np.ndarray] = list(base)
        self.edge = edge
        self.splits: dict[tuple[int, int], list[int]] = {}

    def add(self, pts: np.ndarray) -> np.ndarray:
        ids = np.arange(len(self.rows), len(self.rows) + len(pts))
        self.rows.extend(pts)
        return ids

    def split(self, a: int, b: int) -> list[int]:
        """Point ids along edge a -> b, including a, excluding b."""
        key = (min(a, b), max(a, b))
        if key not in self.splits:
            pa, pb = self.rows[key[0]], self.rows[key[1]]
            n = max(1, int(np.ceil(np.linalg.norm(pb - pa) / self.edge))) if np.isfinite(self.edge) else 1
            inner = self.add(pa + np.arange(1, n)[:, None] / n * (pb - pa)).tolist()
            self.splits[key] = [key[0], *inner, key[1]]
        ids = self.splits[key]
        return ids[:-1] if a == key[0] else ids[::-1][:-1]


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.cross`` for 3-vectors without its per-call overhead (hot in the facet loop)."""
    return a[..., [1, 2, 0]] * b[..., [2, 0, 1]] - a[..., [2, 0, 1]] * b[..., [1, 2, 0]]


def _merge_vertices(vertices: np.ndarray, tol: float) -> np.ndarray:
    """Canonical id per Voronoi vertex, merging those closer than ``tol`` (degenerate circumcentres)."""
    parent = np.arange(len(vertices))
    for i, j in sorted(cKDTree(vertices).query_pairs(tol)):
        ri, rj = parent[i], parent[j]
        while parent[ri] != ri:
            ri = parent[ri]
        while parent[rj] != rj:
            rj = parent[rj]
        parent[max(ri, rj)] = min(ri, rj)
    for i in range(len(parent)):
        while parent[parent[i]] != parent[i]:
            parent[i] = parent[parent[i]]
    return parent


def _resample(loop: np.ndarray, n: int) -> np.ndarray:
    """``n`` points evenly spaced by arc length along a closed 2D polyline."""
    closed = np.vstack([loop, loop[:1]])
    seg = np.linalg.norm(np.diff(closed, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    t = np.arange(n) / n * s[-1]
    return np.column_stack([np.interp(t, s, closed[:, 0]), np.interp(t, s, closed[:, 1])])


def _zip(outer: np.ndarray, inner: np.ndarray, angle_o: np.ndarray, angle_i: np.ndarray) -> list[tuple[int, int, int]]:
    """Triangulate the annulus between two CCW loops (ids ``outer``, ``inner``) by polar angle."""
    o0, i0 = int(np.argmin(angle_o)), int(np.argmin(angle_i))
    oo, ii = np.roll(outer, -o0), np.roll(inner, -i0)
    ao, ai = np.roll(angle_o, -o0), np.roll(angle_i, -i0)
    ao, ai = np.append(ao, ao[0] + 2 * np.pi), np.append(ai, ai[0] + 2 * np.pi)
    oo, ii = np.append(oo, oo[0]), np.append(ii, ii[0])
    m, n = len(oo) - 1, len(ii) - 1
    tris: list[tuple[int, int, int]] = []
    i = j = 0
    while i < m or j < n:
        if j == n or (i < m and ao[i + 1] <= ai[j + 1]):
            tris.append((oo[i], oo[i + 1], ii[j]))
            i += 1
        else:
            tris.append((oo[i], ii[j + 1], ii[j]))
            j += 1
    return tris


def _triangulate_facet(store: _Points, loop: list[int], normal: np.ndarray, edge: float) -> np.ndarray:
    """Triangles (global ids, counter-clockwise about ``normal``) of a convex facet: the boundary
    (edges split to ``edge``) and shrunken copies of it, zipped ring to ring, fanned to the centre."""
    if not np.isfinite(edge):  # no refinement: the fan alone
        ids = np.asarray(loop)
        pts = np.asarray([store.rows[i] for i in loop])
        centre = pts.mean(axis=0)
        if (_cross(pts - centre, np.roll(pts, -1, axis=0) - centre) @ normal).min() <= 2e-14:
            raise DegenerateCells("facet triangulation folded")
        return np.column_stack([ids, np.roll(ids, -1), np.full(len(ids), store.add(centre[None])[0])])
    boundary: list[int] = []
    for a, b in zip(loop, loop[1:] + loop[:1], strict=False):
        boundary += store.split(a, b)
    bpts = np.asarray([store.rows[i] for i in boundary])
    centre = bpts.mean(axis=0)
    e1 = bpts[0] - centre
    e1 -= normal * (e1 @ normal)
    e1 /= np.linalg.norm(e1)
    e2 = _cross(normal, e1)
    b2 = np.column_stack([(bpts - centre) @ e1, (bpts - centre) @ e2])
    perimeter = float(np.linalg.norm(b2 - np.roll(b2, 1, axis=0), axis=1).sum())
    rings = max(1, int(np.ceil(np.linalg.norm(b2, axis=1).max() / edge))) if np.isfinite(edge) else 1
    ids2, pts2 = [np.asarray(boundary)], [b2]
    for r in range(rings - 1, 0, -1):
        ring = _resample(b2, max(3, int(np.ceil(perimeter * r / rings / edge)))) * (r / rings)
        pts2.append(ring)
        ids2.append(store.add(centre + ring @ np.vstack([e1, e2])))
    centre_id = store.add(centre[None])[0]
    tris: list[tuple[int, int, int]] = []
    for (oid, opt), (iid, ipt) in zip(zip(ids2, pts2, strict=False), zip(ids2[1:], pts2[1:], strict=False), strict=False):
        tris += _zip(oid, iid, np.arctan2(opt[:, 1], opt[:, 0]), np.arctan2(ipt[:, 1], ipt[:, 0]))
    last = ids2[-1]
    tris += [(a, b, centre_id) for a, b in zip(last, np.roll(last, -1), strict=False)]
    tri = np.asarray(tris, dtype=np.int64)
    flat = dict(zip(np.concatenate(ids2 + [[centre_id]]).tolist(), np.vstack(pts2 + [np.zeros((1, 2))]), strict=False))
    p = np.asarray([[flat[v] for v in t] for t in tri.tolist()])
    area = 0.5 * ((p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1]) - (p[:, 1, 1] - p[:, 0, 1]) * (p[:, 2, 0] - p[:, 0, 0]))
    poly = 0.5 * float(np.sum(b2[:, 0] * np.roll(b2[:, 1], -1) - np.roll(b2[:, 0], -1) * b2[:, 1]))
    if area.min() <= 1e-14 or abs(area.sum() - poly) > 1e-9 * max(poly, 1e-12):
        raise DegenerateCells("facet triangulation folded")
    return tri


def build_cells(
    seeds: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    edge: float,
    labels: np.ndarray | None = None,
    mirror_band: float | None = None,
) -> CellComplex:
    """Refined Voronoi cells of ``seeds`` (k, 3) inside the box [lo, hi]; ``edge=inf``: no refinement.

    ``labels`` (k,) in [0, g): merge the cells of equal label into g cells (the facets between
    them are dropped; neighbours are labels). ``mirror_band``: mirror only the seeds this close to
    a box face (enough when seeds are dense; default all).
    """
    k = len(seeds)
    group = np.arange(k) if labels is None else np.asarray(labels, dtype=np.int64)
    g = int(group.max()) + 1
    mirrors = [seeds]
    for axis in range(3):
        for bound in (lo[axis], hi[axis]):
            m = seeds.copy()
            if mirror_band is not None:
                m = m[np.abs(m[:, axis] - bound) < mirror_band]
            m[:, axis] = 2 * bound - m[:, axis]
            mirrors.append(m)
    sites = np.vstack(mirrors)
    vor = Voronoi(sites)
    canon = _merge_vertices(vor.vertices, 1e-9 * float(np.max(hi - lo)))
    store = _Points(vor.vertices, edge)
    tris: list[list[np.ndarray]] = [[] for _ in range(g)]
    nbrs: list[list[np.ndarray]] = [[] for _ in range(g)]
    if any(-1 in vor.regions[r] for r in vor.point_region[:k]):
        raise DegenerateCells("unbounded cell")
    pq = vor.ridge_points
    side = np.where(pq < k, group[np.minimum(pq, k - 1)], -1 - pq)  # a mirror site is its own group
    for r in np.flatnonzero((pq.min(axis=1) < k) & (side[:, 0] != side[:, 1])):
        (p, q), ridge = pq[r], vor.ridge_vertices[r]
        if p >= k:
            p, q = q, p
        ids = list(dict.fromkeys(int(canon[v]) for v in ridge))
        if len(ids) < 3:
            continue  # a facet collapsed to an edge or point by merging: no area
        normal = sites[q] - sites[p]
        normal /= np.linalg.norm(normal)
        pts = vor.vertices[ids]
        centre = pts.mean(axis=0)
        e1 = pts[0] - centre
        e1 -= normal * (e1 @ normal)
        e1 /= np.linalg.norm(e1)
        e2 = _cross(normal, e1)
        order = np.argsort(np.arctan2((pts - centre) @ e2, (pts - centre) @ e1))
        facet = _triangulate_facet(store, [ids[i] for i in order], normal, edge)
        tris[group[p]].append(facet)
        nbrs[group[p]].append(np.full(len(facet), group[q] if q < k else g, dtype=np.int64))
        if q < k:
            tris[group[q]].append(facet[:, ::-1])
            nbrs[group[q]].append(np.full(len(facet), group[p], dtype=np.int64))
    points = np.asarray(store.rows)
    return CellComplex(
        points=points,
        triangles=[np.vstack(t) for t in tris],
        neighbours=[np.concatenate(n) for n in nbrs],
        box=g,
    )
