"""Physically based fracture after Sellán et al. 2022, "Breaking Good: Fracture Modes for Realtime
Destruction" (ACM TOG), the simulation Breaking Bad was made with.

Recipe, per object (cached: every fracture of the same mesh reuses it, as the paper precomputes
its modes once and breaks in real time):

1. **Tetrahedralise** the watertight mesh with TetGen (pip ``tetgen``; the input surface is kept
   exactly, Steiner points are added inside, so the tets tile the mesh and their volumes add up
   to its volume; :func:`tetrahedralise`).
2. **Fracture modes**: the lowest generalised eigenvectors ``L φ = λ M φ`` of a discontinuity
   energy on the dual graph of the tets (one value per tet; ``L`` penalises the jump across each
   shared face by its area over the distance of the tet centroids, ``M`` = tet volumes), solved with
   ``scipy.sparse.linalg.eigsh`` in shift-invert mode. The paper's modes minimise an L1 (sparse)
   jump energy with a sequence of convex problems, which makes them piecewise constant: breaks.
   Here that energy is approached by iteratively reweighted least squares (``sharpen`` rounds:
   each face's weight is divided by the current jump of the modes there), which concentrates the
   jumps on a few cut surfaces without a convex solver. Departure: scalar (per-tet) modes, not the
   paper's 3D per-tet displacements, so the impact's direction only moves where its load acts.
3. **Impact**: a random point on the surface, a random direction into the object and a load that
   falls off with distance from a point ``impact_radius`` deep along it; its modal static response
   ``u = Σ φ_i (φ_iᵀ M g) / λ_i`` is the displacement the impact causes.
4. **Split** the tets where ``u`` jumps: regions are merged greedily across the faces with the
   smallest jump per unit length (area-weighted mean over the shared boundary), regions smaller
   than ``min_volume_ratio * V / K`` first (Breaking Bad's volume constraint), until K remain. A cut
   therefore follows tet facets (jagged at the tet scale) along the highest strain, and the small
   pieces near the impact survive as debris when their boundary strains most.
5. **Extract** each piece's closed surface: its tets' faces whose other side is not in the piece.
   A fracture face is a tet face between two pieces, used by both (reversed), so neighbours share
   their fracture faces exactly (same vertex coordinates). Tets are moved between pieces until
   every piece is one edge-manifold, watertight component.

A draw that fails a constraint is redrawn from the next seed sub-stream. Each returned piece
carries ``face_attributes["neighbour"]``: -1 on the original surface, j on faces shared with
piece j.
"""

from __future__ import annotations

import hashlib
import heapq
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import trimesh
from scipy.sparse.csgraph import connected_components
from scipy.sparse.linalg import eigsh

from sare.interfaces import Fracturer

from .voronoi import FractureError, _Rejected

#: a tet's four faces, outward for a positively oriented tet (a, b, c, d)
_TET_FACES = np.array([[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]])
#: rounds of moving tets between pieces to make every piece edge-manifold and connected
_REPAIR_ROUNDS = 30


@dataclass
class TetModel:
    """A tetrahedralised mesh with its dual graph and fracture modes (all per tet)."""

    nodes: np.ndarray  # (n, 3)
    tets: np.ndarray  # (t, 4), positively oriented
    volumes: np.ndarray  # (t,)
    centroids: np.ndarray  # (t, 3)
    pairs: np.ndarray  # (e, 2) tets sharing a face
    pair_faces: np.ndarray  # (e, 3) that face, outward from pairs[:, 0]
    pair_area: np.ndarray  # (e,)
    pair_dist: np.ndarray  # (e,) centroid distance
    outer_tet: np.ndarray  # (b,) tet of each boundary face
    outer_faces: np.ndarray  # (b, 3) outward
    eigenvalues: np.ndarray  # (m,)
    modes: np.ndarray  # (t, m), M-orthonormal


def tetrahedralise(mesh: trimesh.Trimesh, edge: float, max_tets: int) -> tuple[np.ndarray, np.ndarray]:
    """TetGen tets of ``mesh``: nodes (n, 3), tets (t, 4) positively oriented.

    The surface is first split (exactly, edge midpoints) to edges <= 2 ``edge`` and then kept
    as it is (``Y``: no Steiner points on it, so the tets' volumes add up to the mesh's);
    inside, tets are bounded by a regular tet of edge ``edge`` (coarser when that would exceed
    about ``max_tets``) at radius-edge ratio 2 (``q2``; tighter ratios explode in thin walls). If
    TetGen cannot keep the surface, it may refine it (then the surface moves by rounding only).
    """
    import tetgen

    max_volume = max(edge**3 / (6 * np.sqrt(2)), float(mesh.volume) / max_tets)
    vertices, faces = trimesh.remesh.subdivide_to_size(mesh.vertices, mesh.faces, max_edge=2 * edge)
    last: Exception | None = None
    for switches in (f"pq2YMQa{max_volume:.6e}", f"pq2MQa{max_volume:.6e}"):
        gen = tetgen.TetGen(np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int32))
        try:
            nodes, tets = gen.tetrahedralize(switches=switches)[:2]
            break
        except RuntimeError as exc:
            last = exc
    else:
        raise FractureError(f"TetGen cannot tetrahedralise the mesh ({last}); it may self-intersect: repair or remesh it")
    nodes, tets = np.asarray(nodes, dtype=np.float64), np.asarray(tets, dtype=np.int64)
    p = nodes[tets]
    signed = np.einsum("ij,ij->i", p[:, 1] - p[:, 0], np.cross(p[:, 2] - p[:, 0], p[:, 3] - p[:, 0]))
    tets[signed < 0] = tets[signed < 0][:, [0, 2, 1, 3]]
    keep = np.abs(signed) > 0
    if len(tets) == 0 or not keep.any():
        raise FractureError("TetGen returned no tetrahedra for this mesh; repair or remesh it")
    return nodes, tets[keep]


def _faces(nodes: np.ndarray, tets: np.ndarray) -> tuple[np.ndarray, ...]:
    """Interior face pairs (tet a, tet b, face outward from a) and boundary faces of the tets."""
    faces = tets[:, _TET_FACES].reshape(-1, 3)
    owner = np.repeat(np.arange(len(tets)), 4)
    key = np.sort(faces, axis=1)
    _, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.ravel()
    if counts.max() > 2:
        raise FractureError("the tet mesh is not a manifold (a face in more than two tets); repair the input mesh")
    order = np.argsort(inverse, kind="stable")
    shared = counts[inverse[order]] == 2
    first = order[shared][0::2]
    second = order[shared][1::2]
    single = order[~shared]
    return np.column_stack([owner[first], owner[second]]), faces[first], owner[single], faces[single]


def _modes(model_graph: tuple[np.ndarray, ...], volumes: np.ndarray, count: int, sharpen: int) -> tuple[np.ndarray, np.ndarray]:
    """Lowest ``count`` non-constant eigenpairs of the (reweighted) jump energy, M-orthonormal."""
    pairs, area, dist = model_graph
    t = len(volumes)
    count = min(count, t - 2)
    mass = sp.diags(volumes)
    base = area / dist
    weight = base
    v0 = np.cos(np.arange(t) * 0.7) + 1.5  # fixed start vector: ARPACK is then deterministic
    for round_ in range(sharpen + 1):
        off = sp.coo_matrix((np.concatenate([-weight, -weight]), (np.concatenate([pairs[:, 0], pairs[:, 1]]), np.concatenate([pairs[:, 1], pairs[:, 0]]))), shape=(t, t))
        lap = (off - sp.diags(np.asarray(off.sum(axis=1)).ravel())).tocsc()
        sigma = -1e-3 * float(weight.sum() / volumes.sum())  # just below 0: L - sigma M is definite
        vals, vecs = eigsh(lap, k=count + 1, M=mass.tocsc(), sigma=sigma, which="LM", v0=v0)
        order = np.argsort(vals)
        vals, vecs = vals[order][1:], vecs[:, order][:, 1:]  # drop the constant (rigid) mode
        if round_ < sharpen:  # IRLS step towards the L1 jump energy: divide by the current jump
            jump = np.sqrt((((vecs[pairs[:, 0]] - vecs[pairs[:, 1]]) / dist[:, None]) ** 2 / np.maximum(vals, 1e-12)).sum(axis=1))
            weight = base / np.maximum(jump, 0.1 * float(np.median(jump)) + 1e-30)
    return np.maximum(vals, 1e-12), vecs


def build_model(mesh: trimesh.Trimesh, edge: float, max_tets: int, modes: int, sharpen: int) -> TetModel:
    """Tetrahedralise ``mesh`` and compute its fracture modes (see the module docstring)."""
    nodes, tets = tetrahedralise(mesh, edge, max_tets)
    p = nodes[tets]
    volumes = np.einsum("ij,ij->i", p[:, 1] - p[:, 0], np.cross(p[:, 2] - p[:, 0], p[:, 3] - p[:, 0])) / 6
    centroids = p.mean(axis=1)
    pairs, pair_faces, outer_tet, outer_faces = _faces(nodes, tets)
    if len(tets) < 3:
        raise FractureError(f"the mesh gives only {len(tets)} tetrahedra; it is too simple to fracture")
    graph = sp.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(tets), len(tets)))
    parts = connected_components(graph, directed=False)[0]
    if parts != 1:
        raise FractureError(f"the mesh has {parts} separate parts; fracture each part on its own")
    tri = nodes[pair_faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    dist = np.maximum(np.linalg.norm(centroids[pairs[:, 0]] - centroids[pairs[:, 1]], axis=1), 1e-12)
    area = np.maximum(area, 1e-30)
    vals, vecs = _modes((pairs, area, dist), volumes, modes, sharpen)
    return TetModel(nodes, tets, volumes, centroids, pairs, pair_faces, area, dist, outer_tet, outer_faces, vals, vecs)


def impact_response(model: TetModel, mesh: trimesh.Trimesh, radius: float, rng: np.random.Generator) -> np.ndarray:
    """Per-tet displacement (modal static response) of a random impact on the surface of ``mesh``."""
    tri = mesh.triangles
    face = rng.choice(len(tri), p=mesh.area_faces / mesh.area_faces.sum())
    u, v = rng.random(2)
    if u + v > 1:
        u, v = 1 - u, 1 - v
    point = tri[face, 0] + u * (tri[face, 1] - tri[face, 0]) + v * (tri[face, 2] - tri[face, 0])
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    inward = -mesh.face_normals[face]
    if direction @ inward < 0:
        direction -= 2 * (direction @ inward) * inward  # reflect into the object
    centre = point + radius * direction
    load = np.exp(-np.sum((model.centroids - centre) ** 2, axis=1) / (2 * radius**2))
    coeff = (model.modes.T @ (model.volumes * load)) / model.eigenvalues
    return model.modes @ coeff


def segment(model: TetModel, displacement: np.ndarray, k: int, min_volume: float) -> np.ndarray:
    """Labels (t,) in [0, k): tet regions merged across their lowest-strain boundaries, regions
    below ``min_volume`` first (see the module docstring)."""
    a, b = model.pairs[:, 0], model.pairs[:, 1]
    strain = np.abs(displacement[a] - displacement[b]) / model.pair_dist
    t = len(model.tets)
    parent = np.arange(t)
    volume = model.volumes.astype(np.float64).copy()

    def find(i: int) -> int:
        root = i
        while parent[root] != root:
            root = parent[root]
        while parent[i] != root:
            parent[i], i = root, parent[i]
        return root

    regions = t
    # small regions first: Kruskal over the faces by strain, joining while a side is too small
    for i, j in zip(a[np.argsort(strain, kind="stable")].tolist(), b[np.argsort(strain, kind="stable")].tolist(), strict=True):
        ri, rj = find(i), find(j)
        if ri != rj and min(volume[ri], volume[rj]) < min_volume and regions > k:
            parent[rj] = ri
            volume[ri] += volume[rj]
            regions -= 1
    root = np.array([find(i) for i in range(t)])
    # then whole regions, across the boundary of least area-weighted mean strain
    ra, rb = np.minimum(root[a], root[b]), np.maximum(root[a], root[b])
    cross = ra != rb
    keys, inverse = np.unique(np.column_stack([ra[cross], rb[cross]]), axis=0, return_inverse=True)
    inverse = inverse.ravel()
    sums = np.bincount(inverse, weights=(strain * model.pair_area)[cross])
    areas = np.bincount(inverse, weights=model.pair_area[cross])
    nbr: dict[int, dict[int, list[float]]] = {int(r): {} for r in np.unique(root)}
    for (i, j), s, w in zip(keys.tolist(), sums.tolist(), areas.tolist(), strict=True):
        nbr[i][j] = nbr[j][i] = [s, w]
    stamp = dict.fromkeys(nbr, 0)
    heap = [(s / w, i, j, 0, 0) for (i, j), s, w in zip(keys.tolist(), sums.tolist(), areas.tolist(), strict=True)]
    heapq.heapify(heap)
    while regions > k and heap:
        _, i, j, si, sj = heapq.heappop(heap)
        if i not in nbr or j not in nbr or stamp[i] != si or stamp[j] != sj:
            continue
        merged = nbr.pop(j)
        del merged[i], nbr[i][j]
        for n, (s, w) in merged.items():
            del nbr[n][j]
            if n in nbr[i]:
                nbr[i][n][0] += s
                nbr[i][n][1] += w
            else:
                nbr[i][n] = nbr[n][i] = [s, w]
        parent[j] = i
        stamp[i] += 1
        regions -= 1
        for n, (s, w) in nbr[i].items():
            heapq.heappush(heap, (s / w, i, n, stamp[i], stamp[n]) if i < n else (s / w, n, i, stamp[n], stamp[i]))
    root = np.array([find(i) for i in range(t)])
    return np.unique(root, return_inverse=True)[1].ravel()


def _edge_incidence(tets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Edge id of each tet's six edges (t, 6) and the edges' node pairs."""
    local = np.array([[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]])
    edges = np.sort(tets[:, local], axis=2).reshape(-1, 2)
    uniq, inverse = np.unique(edges, axis=0, return_inverse=True)
    return inverse.reshape(len(tets), 6), uniq


def _surface(model: TetModel, labels: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every piece's boundary faces: (owner piece, face nodes outward, neighbour piece or -1)."""
    a, b = model.pairs[:, 0], model.pairs[:, 1]
    cut = labels[a] != labels[b]
    la, lb = labels[a[cut]], labels[b[cut]]
    faces = model.pair_faces[cut]
    owner = np.concatenate([labels[model.outer_tet], la, lb])
    nodes = np.vstack([model.outer_faces, faces, faces[:, ::-1]])
    other = np.concatenate([np.full(len(model.outer_tet), -1), lb, la])
    return owner, nodes, other


def _bad_edges(owner: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(piece, node pair) of edges used by more than two of that piece's boundary faces."""
    edges = np.sort(np.stack([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]], axis=1), axis=2).reshape(-1, 2)
    rows = np.column_stack([np.repeat(owner, 3), edges])
    uniq, counts = np.unique(rows, axis=0, return_counts=True)
    bad = uniq[counts > 2]
    return bad[:, 0], bad[:, 1:]


def repair(model: TetModel, labels: np.ndarray, k: int) -> np.ndarray:
    """Move tets between pieces until each piece is one connected, edge-manifold solid."""
    labels = labels.copy()
    t = len(model.tets)
    a, b = model.pairs[:, 0], model.pairs[:, 1]
    tet_edges, edge_nodes = _edge_incidence(model.tets)
    edge_index = {tuple(e): n for n, e in enumerate(edge_nodes.tolist())}
    by_edge = sp.csr_matrix((np.ones(6 * t), (tet_edges.ravel(), np.repeat(np.arange(t), 6))), shape=(len(edge_nodes), t))
    adjacency = sp.coo_matrix((np.ones(2 * len(a)), (np.concatenate([a, b]), np.concatenate([b, a]))), shape=(t, t)).tocsr()

    def move(tet: int) -> None:
        near = labels[adjacency.indices[adjacency.indptr[tet] : adjacency.indptr[tet + 1]]]
        near = near[near != labels[tet]]
        if len(near):
            labels[tet] = np.bincount(near).argmax()

    for _ in range(_REPAIR_ROUNDS):
        changed = False
        # connectivity: every piece one face-connected component (others join a neighbour)
        same = labels[a] == labels[b]
        graph = sp.coo_matrix((np.ones(int(same.sum())), (a[same], b[same])), shape=(t, t))
        _, comp = connected_components(graph, directed=False)
        size = np.bincount(comp, weights=model.volumes)
        comp_label = np.zeros(len(size), dtype=np.int64)
        comp_label[comp] = labels
        order = np.argsort(-size, kind="stable")
        best = order[np.unique(comp_label[order], return_index=True)[1]]  # the largest part of each piece
        stray = ~np.isin(comp, best)
        if stray.any():
            for tet in np.flatnonzero(stray):
                move(int(tet))
            changed = True
            continue
        owner, faces, _ = _surface(model, labels)
        bad_piece, bad_edge = _bad_edges(owner, faces)
        for piece, (u, v) in zip(bad_piece.tolist(), bad_edge.tolist(), strict=True):
            around = by_edge.indices[by_edge.indptr[edge_index[(u, v)]] : by_edge.indptr[edge_index[(u, v)] + 1]]
            mine = around[labels[around] == piece]
            if len(mine) > 1:  # two or more fans of the piece meet at the edge: keep the largest
                sub = np.isin(a, mine) & np.isin(b, mine)
                fans = connected_components(sp.coo_matrix((np.ones(int(sub.sum())), (np.searchsorted(mine, a[sub]), np.searchsorted(mine, b[sub]))), shape=(len(mine), len(mine))), directed=False)[1]
                keep = np.argmax(np.bincount(fans, weights=model.volumes[mine]))
                for tet in mine[fans != keep]:
                    move(int(tet))
            else:  # one tet touching other pieces' fans: move it
                move(int(mine[0]))
            changed = True
        if not changed:
            return labels
    raise _Rejected("pieces could not be made manifold")


def extract(model: TetModel, labels: np.ndarray, k: int) -> list[trimesh.Trimesh]:
    """Each piece's closed surface, fracture faces labelled with the neighbouring piece."""
    owner, faces, other = _surface(model, labels)
    pieces = []
    for i in range(k):
        mine = owner == i
        used, local = np.unique(faces[mine], return_inverse=True)
        piece = trimesh.Trimesh(vertices=model.nodes[used], faces=local.reshape(-1, 3), process=False)
        piece.face_attributes["neighbour"] = other[mine]
        pieces.append(piece)
    return pieces


class ModesFracturer(Fracturer):
    """Fracture modes of a tet mesh, broken by a random impact (module docstring).

    ``tet_edge``: target tet edge length (object units; shapes are ~1 across); ``max_tets``: tet
    budget (coarser tets for large volumes); ``modes``: fracture modes kept; ``sharpen``: IRLS
    rounds towards the paper's sparse (L1) modes (0: plain quadratic energy); ``impact_radius``:
    reach of the impact's load; ``min_volume_ratio``: every piece >= ratio * V / K (small debris
    pieces above it are kept); ``max_tries``: impacts drawn before giving up; ``max_pieces``:
    largest K accepted.
    """

    def __init__(
        self,
        tet_edge: float = 0.05,
        max_tets: int = 8000,
        modes: int = 8,
        sharpen: int = 1,
        impact_radius: float = 0.1,
        min_volume_ratio: float = 1 / 50,
        max_tries: int = 10,
        max_pieces: int = 20,
    ):
        if tet_edge <= 0 or max_tets < 10 or modes < 1 or sharpen < 0 or impact_radius <= 0:
            raise ValueError("need tet_edge > 0, max_tets >= 10, modes >= 1, sharpen >= 0, impact_radius > 0")
        if not 0 <= min_volume_ratio < 1 or max_tries < 1 or max_pieces < 2:
            raise ValueError("need 0 <= min_volume_ratio < 1, max_tries >= 1, max_pieces >= 2")
        self.tet_edge, self.max_tets, self.modes, self.sharpen = tet_edge, max_tets, modes, sharpen
        self.impact_radius, self.min_volume_ratio, self.max_tries, self.max_pieces = impact_radius, min_volume_ratio, max_tries, max_pieces
        self._cache: tuple[str, TetModel] | None = None

    def model(self, mesh: trimesh.Trimesh) -> TetModel:
        """The tet mesh and modes of ``mesh`` (the last one is cached: fractures of one object share it)."""
        key = hashlib.sha1(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes() + np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes()).hexdigest()
        if self._cache is None or self._cache[0] != key:
            self._cache = (key, build_model(mesh, self.tet_edge, self.max_tets, self.modes, self.sharpen))
        return self._cache[1]

    def fracture(self, mesh: trimesh.Trimesh, num_pieces: int, seed: int) -> list[trimesh.Trimesh]:
        _check(mesh, num_pieces, self.max_pieces)
        k = int(num_pieces)
        model = self.model(mesh)
        if len(model.tets) < 4 * k:
            raise FractureError(f"{len(model.tets)} tetrahedra are too few for {k} pieces; lower tet_edge or use fewer pieces")
        total = float(model.volumes.sum())
        min_volume = self.min_volume_ratio * total / k
        reasons: list[str] = []
        for attempt in range(self.max_tries):
            rng = np.random.default_rng([int(seed), attempt])
            try:
                labels = segment(model, impact_response(model, mesh, self.impact_radius, rng), k, min_volume)
                labels = repair(model, labels, k)
                volumes = np.bincount(labels, weights=model.volumes, minlength=k)
                if (volumes < min_volume).any() or len(np.unique(labels)) != k:
                    raise _Rejected("a piece is below the volume constraint")
                pieces = extract(model, labels, k)
                if not all(p.is_watertight and p.is_winding_consistent for p in pieces):
                    raise _Rejected("a piece is not watertight")
                return pieces
            except _Rejected as exc:
                reasons.append(str(exc))
        common = max(set(reasons), key=reasons.count)
        raise FractureError(
            f"no valid {k}-piece fracture in {self.max_tries} impacts (most often: {common}); "
            "use fewer pieces, a lower min_volume_ratio or a larger max_tries"
        )


def _check(mesh: trimesh.Trimesh, num_pieces: int, max_pieces: int) -> None:
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise FractureError("fracture input must be a non-empty triangle mesh")
    if not np.all(np.isfinite(mesh.vertices)):
        raise FractureError("fracture input has NaN or infinite vertex coordinates; clean the mesh first")
    if not mesh.is_watertight:
        raise FractureError("fracture input is not watertight (open boundary or non-manifold edges); repair it, e.g. with trimesh.repair.fill_holes or a remesher")
    if mesh.volume <= 0:
        raise FractureError("fracture input has non-positive volume (inverted faces?); fix its orientation")
    if not isinstance(num_pieces, (int, np.integer)) or num_pieces < 2:
        raise FractureError(f"num_pieces must be an integer >= 2, got {num_pieces!r}")
    if num_pieces > max_pieces:
        raise FractureError(f"num_pieces {num_pieces} exceeds max_pieces={max_pieces}; raise max_pieces")
