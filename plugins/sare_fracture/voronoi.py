"""Break a watertight mesh into K watertight pieces along rough, mating fracture surfaces.

Recipe: K seeds uniformly inside the mesh; their Voronoi cells (clipped to a box around the mesh)
are triangulated once per shared facet and refined (:mod:`.cells`); the cell complex is bent by a
smooth bijective warp (:mod:`.warp`); each piece is ``mesh ∩ warped cell`` (manifold3d). Two
neighbours are cut by the SAME warped triangles, so their fracture surfaces mate and the pieces
tile the mesh; the outer surface stays the original one. A draw is rejected and redrawn from the
next seed sub-stream when a piece is disconnected or smaller than
``min_volume_ratio * V / K`` (Breaking Bad's volume constraint), or volumes do not add up.

Each returned piece carries ``face_attributes["neighbour"]``: -1 on the original surface, j on
faces cut by the facet shared with piece j (exact fracture labels).
"""

from __future__ import annotations

import numpy as np
import trimesh
from manifold3d import Manifold, Mesh64
from scipy.spatial import cKDTree

from sare.data.shapes import trimesh_to_manifold
from sare.errors import SareError
from sare.interfaces import Fracturer

from .cells import CellComplex, DegenerateCells, build_cells
from .warp import WarpField, lipschitz_bound

VOLUME_RTOL = 1e-6
#: RoughFracturer: at most this many small cells (memory and time of the Voronoi diagram)
MAX_SMALL_CELLS = 60000
#: RoughFracturer's ridged warp: amplitude halves per octave, three wave directions per octave
RIDGE_PERSISTENCE, RIDGE_WAVES = 0.5, 3


class FractureError(SareError):
    """The input mesh cannot be fractured as asked."""


class _Rejected(Exception):
    """One random draw failed a constraint; try the next sub-stream."""


def _inside(points: np.ndarray, mesh: trimesh.Trimesh, chunk: int = 128) -> np.ndarray:
    """Generalised winding number > 1/2 (robust point-in-mesh without a ray tree)."""
    tris = mesh.triangles
    out = np.empty(len(points), dtype=bool)
    for s in range(0, len(points), chunk):
        rel = tris[None, :, :, :] - points[s : s + chunk, None, None, :]
        a, b, c = rel[:, :, 0], rel[:, :, 1], rel[:, :, 2]
        la, lb, lc = (np.linalg.norm(v, axis=-1) for v in (a, b, c))
        det = np.einsum("ptd,ptd->pt", a, np.cross(b, c))
        dot = lambda u, v: np.einsum("ptd,ptd->pt", u, v)  # noqa: E731
        denom = la * lb * lc + dot(a, b) * lc + dot(b, c) * la + dot(c, a) * lb
        out[s : s + chunk] = np.arctan2(det, denom).sum(axis=1) / (2 * np.pi) > 0.5
    return out


def _seeds(mesh: trimesh.Trimesh, k: int, rng: np.random.Generator) -> np.ndarray:
    lo, hi = mesh.bounds
    found: list[np.ndarray] = []
    for _ in range(50):
        cand = rng.uniform(lo, hi, size=(max(64, 16 * k), 3))
        found.extend(cand[_inside(cand, mesh)])
        if len(found) >= k:
            return np.asarray(found[:k])
    raise _Rejected("could not place seeds inside the mesh")


def _to_trimesh(solid: Manifold, outer: int) -> trimesh.Trimesh:
    m = solid.to_mesh64()
    piece = trimesh.Trimesh(
        vertices=np.asarray(m.vert_properties, dtype=np.float64)[:, :3],
        faces=np.asarray(m.tri_verts, dtype=np.int64),
        process=False,
    )
    label = np.asarray(m.face_id, dtype=np.int64)
    piece.face_attributes["neighbour"] = np.where(label == outer, -1, label)
    return piece


class VoronoiFracturer(Fracturer):
    """Warped-Voronoi fracture (``roughness=0``: planar Voronoi cuts).

    ``roughness``: warp amplitude of the coarsest octave (object units, bounding box ~1);
    ``frequency``: its wavenumber in radians per unit length; ``octaves``: finer octaves add
    detail (amplitude x0.35, frequency x2 each); the defaults keep the warp's Lipschitz bound at 0.87; ``facet_edge``: edge length of the refined cut
    surfaces; ``min_volume_ratio``: every piece >= ratio * V / K; ``max_tries``: redraws before
    giving up; ``max_pieces``: largest K accepted.
    """

    def __init__(
        self,
        roughness: float = 0.06,
        frequency: float = 6.0,
        octaves: int = 2,
        facet_edge: float = 0.04,
        min_volume_ratio: float = 1 / 50,
        max_tries: int = 20,
        max_pieces: int = 64,
    ):
        if roughness < 0 or frequency <= 0 or octaves < 1 or facet_edge <= 0:
            raise ValueError("need roughness >= 0, frequency > 0, octaves >= 1, facet_edge > 0")
        bound = lipschitz_bound(roughness, frequency, octaves)
        if bound >= 1:
            raise ValueError(
                f"roughness*frequency too large: the warp could fold space (Lipschitz bound {bound:.2f} >= 1); "
                "lower roughness or frequency"
            )
        self.roughness, self.frequency, self.octaves = roughness, frequency, octaves
        self.facet_edge = facet_edge if roughness > 0 else float("inf")
        self._set_limits(min_volume_ratio, max_tries, max_pieces)

    def _set_limits(self, min_volume_ratio: float, max_tries: int, max_pieces: int) -> None:
        if not 0 <= min_volume_ratio < 1 or max_tries < 1 or max_pieces < 2:
            raise ValueError("need 0 <= min_volume_ratio < 1, max_tries >= 1, max_pieces >= 2")
        self.min_volume_ratio, self.max_tries, self.max_pieces = min_volume_ratio, max_tries, max_pieces

    def _check(self, mesh: trimesh.Trimesh, num_pieces: int) -> None:
        if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
            raise FractureError("fracture input must be a non-empty triangle mesh")
        if not np.all(np.isfinite(mesh.vertices)):
            raise FractureError("fracture input has NaN or infinite vertex coordinates; clean the mesh first")
        if not mesh.is_watertight:
            raise FractureError(
                "fracture input is not watertight (open boundary or non-manifold edges); repair it, "
                "e.g. with trimesh.repair.fill_holes or a remesher"
            )
        if mesh.volume <= 0:
            raise FractureError("fracture input has non-positive volume (inverted faces?); fix its orientation")
        if not isinstance(num_pieces, (int, np.integer)) or num_pieces < 2:
            raise FractureError(f"num_pieces must be an integer >= 2, got {num_pieces!r}")
        if num_pieces > self.max_pieces:
            raise FractureError(f"num_pieces {num_pieces} exceeds max_pieces={self.max_pieces}; raise the fracturer's max_pieces "
                                "(`sare data generate --max-pieces`, data.generate.fracturer.max_pieces in a recipe)")

    def fracture(self, mesh: trimesh.Trimesh, num_pieces: int, seed: int) -> list[trimesh.Trimesh]:
        self._check(mesh, num_pieces)
        k = int(num_pieces)
        try:
            solid = trimesh_to_manifold(mesh, face_id=np.full(len(mesh.faces), k + 1))
        except ValueError as exc:
            raise FractureError(f"fracture input is not a valid manifold: {exc}") from None
        reasons: list[str] = []
        for attempt in range(self.max_tries):
            rng = np.random.default_rng([int(seed), attempt])
            try:
                return self._attempt(mesh, solid, k, rng)
            except (_Rejected, DegenerateCells) as exc:
                reasons.append(str(exc))
        common = max(set(reasons), key=reasons.count)
        raise FractureError(
            f"no valid {k}-piece fracture in {self.max_tries} tries (most often: {common}); "
            "use fewer pieces, a lower min_volume_ratio or a larger max_tries"
        )

    def _complex(self, mesh: trimesh.Trimesh, k: int, rng: np.random.Generator) -> tuple[CellComplex, np.ndarray]:
        """K cells tiling a box around ``mesh`` and their (warped) point positions."""
        seeds = _seeds(mesh, k, rng)
        lo, hi = mesh.bounds
        warp = WarpField(rng, self.roughness, self.frequency, self.octaves) if self.roughness > 0 else None
        margin = 0.05 * float(np.max(hi - lo)) + (warp.max_displacement if warp else 0.0)
        cells = build_cells(seeds, lo - margin, hi + margin, self.facet_edge)
        return cells, warp(cells.points) if warp else cells.points

    def _attempt(self, mesh: trimesh.Trimesh, solid: Manifold, k: int, rng: np.random.Generator) -> list[trimesh.Trimesh]:
        cells, points = self._complex(mesh, k, rng)
        total = float(mesh.volume)
        pieces: list[trimesh.Trimesh] = []
        for i in range(k):
            tri = cells.triangles[i]
            used, local = np.unique(tri, return_inverse=True)
            cell = Manifold(
                Mesh64(
                    vert_properties=np.ascontiguousarray(points[used], dtype=np.float64),
                    tri_verts=np.ascontiguousarray(local.reshape(-1, 3), dtype=np.uint64),
                    face_id=np.ascontiguousarray(cells.neighbours[i], dtype=np.uint64),
                )
            )
            if cell.is_empty():
                raise _Rejected(f"warped cell {i} is not a manifold ({cell.status()})")
            part = solid ^ cell
            if part.is_empty():
                raise _Rejected(f"piece {i} is empty")
            if len(part.decompose()) != 1:
                raise _Rejected("a piece is disconnected")
            pieces.append(_to_trimesh(part, outer=k + 1))
        volumes = np.array([p.volume for p in pieces])
        if abs(volumes.sum() - total) > VOLUME_RTOL * total:
            raise _Rejected(f"piece volumes sum to {volumes.sum():.9g}, not {total:.9g}")
        if volumes.min() < self.min_volume_ratio * total / k:
            raise _Rejected("a piece is below the volume constraint")
        if not all(p.is_watertight for p in pieces):
            raise _Rejected("a piece is not watertight")
        return pieces


class PlanarFracturer(VoronoiFracturer):
    """Plain Voronoi cells: flat fracture surfaces (trivially matchable; an ablation baseline)."""

    def __init__(self, min_volume_ratio: float = 1 / 50, max_tries: int = 20, max_pieces: int = 64):
        super().__init__(roughness=0.0, min_volume_ratio=min_volume_ratio, max_tries=max_tries, max_pieces=max_pieces)


class RoughFracturer(VoronoiFracturer):
    """Clustered Voronoi fracture: jagged, faceted surfaces like simulated brittle fracture.

    The box around the mesh is tiled by small Voronoi cells (mean spacing ``cell_size``); each
    small cell joins the piece whose seed is nearest after a random ridged warp of space
    (:class:`.warp.WarpField`, triangle-wave profile: ``bend`` amplitude, ``frequency``,
    ``octaves``). A fracture surface is then the union of small planar facets (facets and
    ridges at the cell scale) following bent, ridged boundaries (larger scales). As the warp is
    a bijection (Lipschitz bound < 1) every piece's region is connected; its facets are shared
    with the neighbouring piece, so the surfaces mate exactly. Others as :class:`VoronoiFracturer`.
    """

    def __init__(
        self,
        cell_size: float = 0.05,
        bend: float = 0.07,
        frequency: float = 4.0,
        octaves: int = 3,
        min_volume_ratio: float = 1 / 50,
        max_tries: int = 20,
        max_pieces: int = 64,
    ):
        if cell_size <= 0 or bend < 0 or frequency <= 0 or octaves < 1:
            raise ValueError("need cell_size > 0, bend >= 0, frequency > 0, octaves >= 1")
        bound = lipschitz_bound(bend, frequency, octaves, RIDGE_PERSISTENCE, RIDGE_WAVES, "ridged")
        if bound >= 1:
            raise ValueError(f"bend*frequency too large: the warp could fold space (Lipschitz bound {bound:.2f} >= 1); lower bend or frequency")
        self.cell_size, self.bend, self.frequency, self.octaves = cell_size, bend, frequency, octaves
        self._set_limits(min_volume_ratio, max_tries, max_pieces)

    def _complex(self, mesh: trimesh.Trimesh, k: int, rng: np.random.Generator) -> tuple[CellComplex, np.ndarray]:
        seeds = _seeds(mesh, k, rng)
        lo, hi = mesh.bounds
        margin = 1.5 * self.cell_size
        lo, hi = lo - margin, hi + margin
        count = int(np.ceil(np.prod(hi - lo) / self.cell_size**3))
        if count > MAX_SMALL_CELLS:
            raise FractureError(f"{count} small cells of cell_size={self.cell_size} exceed {MAX_SMALL_CELLS}; raise cell_size")
        small = rng.uniform(lo, hi, size=(count, 3))
        warp = WarpField(rng, self.bend, self.frequency, self.octaves, RIDGE_PERSISTENCE, RIDGE_WAVES, "ridged")
        labels = cKDTree(warp(seeds)).query(warp(small))[1]
        if len(np.unique(labels)) < k:
            raise _Rejected("a piece got no small cell")
        cells = build_cells(small, lo, hi, float("inf"), labels=labels, mirror_band=2 * self.cell_size)
        return cells, cells.points
