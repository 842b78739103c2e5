"""Physically based fracture after Sellán et al. 2022, "Breaking Good: Fracture Modes for Realtime
Destruction" (ACM TOG), the simulation Breaking Bad was made with.

Recipe, per object (cached: every fracture of the same mesh reuses it, as the paper precomputes
its modes once and breaks in real time):

1. **Tetrahedralise a cage**, as the paper does: Delaunay tets (scipy/Qhull) of a jittered lattice
   filling a box around the mesh (:func:`cage_tets`); the object occupies the tets its surface
   crosses and those inside. Measured alternative: TetGen (pip ``tetgen``) tets conforming to the
   surface tiled the 18 families (one needed a fallback), but on revolved meshes every cut then
   followed the surface's meridian edges and came out as a flat plane; a cage independent of the
   surface mesh cuts it anywhere.
2. **Fracture modes**: the lowest generalised eigenvectors ``L φ = λ M φ`` of a discontinuity
   energy on the dual graph of the object's tets (one value per tet; ``L`` penalises the jump
   across each shared face by its area over the distance of the tet centroids, ``M`` = tet
   volumes), solved with ``scipy.sparse.linalg.eigsh`` in shift-invert mode. The paper's modes
   minimise an L1 (sparse) jump energy with a sequence of convex problems, which makes them
   piecewise constant: breaks. Here that energy is approached by iteratively reweighted least
   squares (``sharpen`` rounds: each face's weight is divided by the current jump of the modes
   there), which concentrates the jumps on a few cut surfaces without a convex solver.
   Departure: scalar (per-tet) modes, not the paper's 3D per-tet displacements, so the impact's
   direction only moves where its load acts.
3. **Impact**: a random point on the surface, a random direction into the object and a load that
   falls off with distance from a point ``impact_radius`` deep along it; its modal static response
   ``u = Σ φ_i (φ_iᵀ M g) / λ_i`` is the displacement the impact causes.
4. **Split** the tets where ``u`` jumps: regions are merged greedily across the faces with the
   smallest jump per unit length (area-weighted mean over the shared boundary), regions smaller
   than ``min_volume_ratio * V / K`` first (Breaking Bad's volume constraint), until K remain. A cut
   therefore follows tet facets (jagged at the tet scale) along the highest strain, and the small
   pieces near the impact survive as debris when their boundary strains most.
5. **Cut the surface** along the tet pieces, as the paper cuts its fine mesh: piece i = mesh ∩
   (union of its tets), by manifold3d (:func:`cut`). Neighbours are cut by the same tet faces, so
   their fracture surfaces mate exactly; the outer surface is the mesh's own; volumes add up.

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
from manifold3d import Manifold, Mesh64, OpType
from scipy.sparse.csgraph import connected_components
from scipy.sparse.linalg import eigsh
from scipy.spatial import Delaunay

from sare.data.shapes import trimesh_to_manifold
from sare.interfaces import Fracturer

from .voronoi import FractureError, _inside, _Rejected, _to_trimesh

#: the pieces' volumes must sum to the whole's within this share: the mesh booleans of thin walls
#: (a wine glass's stem) lose up to ~1e-5 to rounding, where a lost or doubled region is >= 1e-2
VOLUME_RTOL = 1e-4

#: a tet's four faces, outward for a positively oriented tet (a, b, c, d)
_TET_FACES = np.array([[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]])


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
    eigenvalues: np.ndarray  # (m,)
    modes: np.ndarray  # (c, m) on the cage tets, M-orthonormal
    cage: np.ndarray  # (t,) bool: tets the object occupies (its surface crosses them, or they lie inside)


def cage_tets(mesh: trimesh.Trimesh, edge: float, max_tets: int) -> tuple[np.ndarray, np.ndarray, Delaunay]:
    """Delaunay tets (scipy/Qhull) of a jittered lattice filling a box around ``mesh``: nodes
    (n, 3), tets (t, 4) positively oriented. Spacing ``edge``, coarser when the box would need
    more than about ``max_tets`` tets. The lattice is jittered from a fixed stream, so the cage
    is unstructured (no preferred cut planes) and the same for every fracture of a mesh."""
    lo, hi = mesh.bounds
    size = hi - lo
    spacing = max(edge, float((np.prod(size + 3 * edge) * 6.5 / max_tets) ** (1 / 3)))
    lo, hi = lo - 1.5 * spacing, hi + 1.5 * spacing
    axes = [np.linspace(lo[d], hi[d], max(3, int(np.ceil((hi[d] - lo[d]) / spacing)) + 1)) for d in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    steps = np.array([ax[1] - ax[0] for ax in axes])
    grid += np.random.default_rng(0).uniform(-0.35, 0.35, size=grid.shape) * steps  # no flat tets, no preferred planes
    tri = Delaunay(grid)
    nodes, tets = tri.points.astype(np.float64), tri.simplices.astype(np.int64)
    p = nodes[tets]
    signed = np.einsum("ij,ij->i", p[:, 1] - p[:, 0], np.cross(p[:, 2] - p[:, 0], p[:, 3] - p[:, 0]))
    tets[signed < 0] = tets[signed < 0][:, [0, 2, 1, 3]]
    return nodes, tets, tri


def _faces(tets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Tets sharing a face (a, b) and that face, outward from a."""
    faces = tets[:, _TET_FACES].reshape(-1, 3)
    owner = np.repeat(np.arange(len(tets)), 4)
    _, inverse, counts = np.unique(np.sort(faces, axis=1), axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.ravel()
    order = np.argsort(inverse, kind="stable")
    shared = order[counts[inverse[order]] == 2]
    return np.column_stack([owner[shared[0::2]], owner[shared[1::2]]]), faces[shared[0::2]]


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


def _restrict(model: TetModel, keep: np.ndarray) -> TetModel:
    """The sub-model of the tets ``keep`` (bool) with their mutual faces (modes left empty)."""
    index = np.full(len(keep), -1)
    index[keep] = np.arange(int(keep.sum()))
    both = keep[model.pairs[:, 0]] & keep[model.pairs[:, 1]]
    return TetModel(model.nodes, model.tets[keep], model.volumes[keep], model.centroids[keep], index[model.pairs[both]],
                    model.pair_faces[both], model.pair_area[both], model.pair_dist[both], np.zeros(0), np.zeros((int(keep.sum()), 0)), keep)


def build_model(mesh: trimesh.Trimesh, edge: float, max_tets: int, modes: int, sharpen: int) -> TetModel:
    """The cage tets around ``mesh``, which of them the object occupies, and their fracture modes."""
    nodes, tets, tri_index = cage_tets(mesh, edge, max_tets)
    p = nodes[tets]
    volumes = np.einsum("ij,ij->i", p[:, 1] - p[:, 0], np.cross(p[:, 2] - p[:, 0], p[:, 3] - p[:, 0])) / 6
    centroids = p.mean(axis=1)
    pairs, pair_faces = _faces(tets)
    tri = nodes[pair_faces]
    area = np.maximum(0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1), 1e-30)
    dist = np.maximum(np.linalg.norm(centroids[pairs[:, 0]] - centroids[pairs[:, 1]], axis=1), 1e-12)
    t = len(tets)
    # the object's tets: those its surface passes through, and the regions between them that lie inside
    band = np.zeros(t, dtype=bool)
    found = tri_index.find_simplex(_surface_samples(mesh, edge))
    band[found[found >= 0]] = True
    rest = ~band[pairs[:, 0]] & ~band[pairs[:, 1]]
    _, region = connected_components(sp.coo_matrix((np.ones(int(rest.sum())), (pairs[rest, 0], pairs[rest, 1])), shape=(t, t)), directed=False)
    first = np.unique(region[~band], return_index=True)[1]
    reps = np.flatnonzero(~band)[first]
    inside_regions = region[reps][_inside(centroids[reps], mesh)]
    cage = band | (np.isin(region, inside_regions) & ~band)
    model = TetModel(nodes, tets, volumes, centroids, pairs, pair_faces, area, dist, np.zeros(0), np.zeros((t, 0)), cage)
    sub = _restrict(model, cage)
    _, group = connected_components(sp.coo_matrix((np.ones(len(sub.pairs)), (sub.pairs[:, 0], sub.pairs[:, 1])), shape=(len(sub.tets),) * 2), directed=False)
    weight = np.bincount(group, weights=sub.volumes)
    if np.sort(weight)[-2:-1].sum() > 0.05 * weight.max():
        raise FractureError(f"the mesh occupies {len(weight)} separate groups of cage tetrahedra (separate parts?); fracture each part on its own or lower tet_edge")
    # slivers the surface only grazes can hang on by an edge: the modes live on the main group,
    # the rest is labelled with its neighbours (:func:`spread`)
    model.cage = cage = np.isin(np.arange(t), np.flatnonzero(cage)[group == np.argmax(weight)])
    sub = _restrict(model, cage)
    if len(sub.tets) < 3:
        raise FractureError(f"the mesh occupies only {len(sub.tets)} cage tetrahedra; lower tet_edge")
    model.eigenvalues, model.modes = _modes((sub.pairs, sub.pair_area, sub.pair_dist), sub.volumes, modes, sharpen)
    return model


def _surface_samples(mesh: trimesh.Trimesh, edge: float) -> np.ndarray:
    """Points on the surface, dense enough (spacing well under ``edge``) to touch every tet it crosses."""
    rng = np.random.default_rng(0)
    count = int(min(400000, max(5000, 60 * mesh.area / edge**2)))
    tris = mesh.triangles
    pick = rng.choice(len(tris), size=count, p=mesh.area_faces / mesh.area_faces.sum())
    u, v = rng.random(count), rng.random(count)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    t = tris[pick]
    return np.vstack([mesh.vertices, t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])])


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


def spread(model: TetModel, cage_labels: np.ndarray) -> np.ndarray:
    """Labels of all tets: the cage's, grown outwards face by face (outside the object they only
    close the cells)."""
    labels = np.full(len(model.tets), -1)
    labels[model.cage] = cage_labels
    a, b = model.pairs[:, 0], model.pairs[:, 1]
    while (labels < 0).any():
        grow = (labels[a] < 0) & (labels[b] >= 0)
        labels[a[grow]] = labels[b[grow]]
        grow = (labels[b] < 0) & (labels[a] >= 0)
        labels[b[grow]] = labels[a[grow]]
    return labels


def smooth(model: TetModel, labels: np.ndarray, rounds: int = 2) -> np.ndarray:
    """Each tet takes the label most of its face neighbours and itself carry (``rounds`` times):
    lone tets and one-tet spikes, which touch their piece by an edge or a vertex only and pinch
    its surface, join their surroundings."""
    a, b = model.pairs[:, 0], model.pairs[:, 1]
    t, k = len(labels), int(labels.max()) + 1
    for _ in range(rounds):
        votes = np.zeros((t, k))
        np.add.at(votes, (a, labels[b]), 1.0)
        np.add.at(votes, (b, labels[a]), 1.0)
        votes[np.arange(t), labels] += 1.5  # ties keep the tet's own label
        labels = votes.argmax(axis=1)
    return labels


def cut(mesh: trimesh.Trimesh, model: TetModel, labels: np.ndarray, k: int) -> list[trimesh.Trimesh]:
    """Each piece = mesh ∩ its cell, the union (manifold3d) of its tets within two face rings of
    the object; a tet face carries the label across it, so a piece's fracture faces know their
    neighbour. Both sides of a fracture are cut by the same tet faces: they mate exactly, and the
    outer surface is the mesh's own."""
    a, b = model.pairs[:, 0], model.pairs[:, 1]
    near = model.cage.copy()
    for _ in range(2):
        near[a[near[b]]] = True
        near[b[near[a]]] = True
    across = np.full((len(model.tets), 4), k, dtype=np.int64)  # label beyond each face (k: outside)
    slot = _face_slots(model)
    across[a, slot[:, 0]] = np.where(near[b], labels[b], k)
    across[b, slot[:, 1]] = np.where(near[a], labels[a], k)
    solid = trimesh_to_manifold(mesh, face_id=np.full(len(mesh.faces), k + 1))
    local = np.ascontiguousarray(_TET_FACES, dtype=np.uint64)
    pieces = []
    for i in range(k):
        tets = np.flatnonzero(near & (labels == i))
        cells = [Manifold(Mesh64(vert_properties=np.ascontiguousarray(model.nodes[model.tets[t]]), tri_verts=local,
                                 face_id=np.ascontiguousarray(across[t], dtype=np.uint64))) for t in tets]
        part = solid ^ Manifold.batch_boolean(cells, OpType.Add)
        if part.is_empty():
            raise _Rejected(f"piece {i} is empty")
        if len(part.decompose()) != 1:
            raise _Rejected("a piece is disconnected")
        pieces.append(_to_trimesh(part, outer=k + 1))
    return pieces


def _face_slots(model: TetModel) -> np.ndarray:
    """For each face pair, which of its four faces (0-3, opposite that vertex) it is in each tet."""
    out = np.empty((len(model.pairs), 2), dtype=np.int64)
    for side in range(2):
        tets = model.tets[model.pairs[:, side]]
        # the face misses exactly one of the tet's vertices: the one not in the shared face
        missing = ~(tets[:, :, None] == model.pair_faces[:, None, :]).any(axis=2)
        out[:, side] = np.argmax(missing, axis=1)
    return out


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
        cage = _restrict(model, model.cage)
        cage.eigenvalues, cage.modes = model.eigenvalues, model.modes
        if len(cage.tets) < 4 * k:
            raise FractureError(f"the mesh occupies {len(cage.tets)} cage tetrahedra, too few for {k} pieces; lower tet_edge or use fewer pieces")
        total = float(mesh.volume)
        min_volume = self.min_volume_ratio * total / k
        reasons: list[str] = []
        for attempt in range(self.max_tries):
            rng = np.random.default_rng([int(seed), attempt])
            try:
                labels = segment(cage, impact_response(cage, mesh, self.impact_radius, rng), k, self.min_volume_ratio * float(cage.volumes.sum()) / k)
                labels = smooth(model, spread(model, labels))
                pieces = cut(mesh, model, labels, k)
                volumes = np.array([p.volume for p in pieces])
                if abs(volumes.sum() - total) > VOLUME_RTOL * total:
                    raise _Rejected(f"piece volumes sum to {volumes.sum():.9g}, not {total:.9g}")
                if volumes.min() < min_volume:
                    raise _Rejected("a piece is below the volume constraint")
                # as a file holds it: vertices at one position are one vertex (a pinch would open it)
                if not all(trimesh.Trimesh(p.vertices, p.faces).is_watertight for p in pieces):
                    raise _Rejected("a piece is pinched (not watertight once its vertices merge)")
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
