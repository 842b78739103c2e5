"""Procedural watertight everyday objects (revolved profiles, thin shells, blobs) for fracturing.

Every family draws its proportions from a numpy ``Generator``; :func:`make_shape` returns a
watertight ``trimesh.Trimesh`` centred at the origin with bounding-box max side 1, like the
unit-box normalisation of Breaking Bad. Solids are built with manifold3d so unions (a mug's
handle) stay manifold.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import trimesh
from manifold3d import CrossSection, Manifold, Mesh64

from sare.errors import SareError

#: circular segments of revolved shapes (faces ~ segments x 2 x profile points)
_SEGMENTS = 40


def manifold_to_trimesh(solid: Manifold) -> trimesh.Trimesh:
    """A manifold3d solid as a float64 trimesh (no vertex merging beyond manifold's own)."""
    mesh = solid.to_mesh64()
    return trimesh.Trimesh(
        vertices=np.asarray(mesh.vert_properties, dtype=np.float64)[:, :3],
        faces=np.asarray(mesh.tri_verts, dtype=np.int64),
        process=False,
    )


def trimesh_to_manifold(mesh: trimesh.Trimesh, face_id: np.ndarray | None = None) -> Manifold:
    """A watertight trimesh as a manifold3d solid (``face_id``: a per-face tag that booleans keep);
    raises ValueError if manifold3d rejects it."""
    tags = None if face_id is None else np.array(face_id, dtype=np.uint64)
    solid = Manifold(
        Mesh64(
            vert_properties=np.array(mesh.vertices, dtype=np.float64, order="C"),
            tri_verts=np.array(mesh.faces, dtype=np.uint64, order="C"),
            face_id=tags,
        )
    )
    if solid.is_empty():
        raise ValueError(f"manifold3d rejected the mesh ({solid.status()})")
    return solid


def _revolve(profile: list[tuple[float, float]]) -> Manifold:
    """Revolve a closed (r, z) polygon (counter-clockwise, r >= 0) around the z axis."""
    return Manifold.revolve(CrossSection([np.asarray(profile, dtype=np.float64)]), _SEGMENTS)


def _shell_profile(zs: np.ndarray, r_out: np.ndarray, thickness: float, bottom: float) -> list[tuple[float, float]]:
    """Closed profile of a hollow vessel open at the top: outer wall up, inner wall down."""
    inner = [(r - thickness, z) for r, z in zip(r_out[::-1], zs[::-1], strict=False) if z >= bottom]
    r_floor = float(np.interp(bottom, zs, r_out)) - thickness
    return [(0.0, 0.0), *zip(r_out.tolist(), zs.tolist(), strict=False), *inner, (r_floor, bottom), (0.0, bottom)]


def _smooth_curve(rng: np.random.Generator, n: int, lo: float, hi: float, knots: int = 5) -> np.ndarray:
    """A smooth random function on [0, 1] sampled at n points, values in [lo, hi]."""
    from scipy.interpolate import CubicSpline

    ctrl = rng.uniform(lo, hi, size=knots)
    return np.clip(CubicSpline(np.linspace(0, 1, knots), ctrl, bc_type="natural")(np.linspace(0, 1, n)), lo, hi)


def _vase(rng: np.random.Generator) -> Manifold:
    h = rng.uniform(1.6, 2.6)
    zs = np.linspace(0.0, h, 24)
    r = _smooth_curve(rng, len(zs), 0.25, 0.7)
    return _revolve(_shell_profile(zs, r, thickness=rng.uniform(0.04, 0.07), bottom=rng.uniform(0.06, 0.12)))


def _bowl(rng: np.random.Generator) -> Manifold:
    radius, h, foot = rng.uniform(0.9, 1.1), rng.uniform(0.4, 0.7), rng.uniform(0.3, 0.5)
    s = np.linspace(0.0, 1.0, 20)
    r = foot + (radius - foot) * s ** rng.uniform(0.4, 0.7)
    return _revolve(_shell_profile(s * h, r, thickness=rng.uniform(0.04, 0.07), bottom=rng.uniform(0.05, 0.08)))


def _bottle(rng: np.random.Generator) -> Manifold:
    h, body = rng.uniform(2.2, 3.2), rng.uniform(0.35, 0.5)
    neck, shoulder = rng.uniform(0.1, 0.16), rng.uniform(0.5, 0.7)
    s = np.linspace(0.0, 1.0, 26)
    blend = np.clip((s - shoulder) / rng.uniform(0.15, 0.25), 0.0, 1.0)
    blend = blend * blend * (3 - 2 * blend)  # smoothstep shoulder
    r = body + (neck - body) * blend
    return _revolve(_shell_profile(s * h, r, thickness=rng.uniform(0.035, 0.05), bottom=0.08))


def _plate(rng: np.random.Generator) -> Manifold:
    radius, h, t = rng.uniform(1.0, 1.2), rng.uniform(0.1, 0.2), rng.uniform(0.035, 0.05)
    flat = radius * rng.uniform(0.5, 0.7)
    s = np.linspace(0.0, 1.0, 10)
    zs = np.concatenate([[0.0], t + s * (h - t)])
    r = np.concatenate([[flat], flat + (radius - flat) * s**1.5])
    return _revolve(_shell_profile(zs, r, thickness=t, bottom=t))


def _mug(rng: np.random.Generator) -> Manifold:
    radius, h, t = rng.uniform(0.4, 0.55), rng.uniform(0.9, 1.3), rng.uniform(0.04, 0.06)
    zs = np.linspace(0.0, h, 12)
    r = radius * (1 + rng.uniform(-0.12, 0.12) * zs / h)
    body = _revolve(_shell_profile(zs, r, thickness=t, bottom=0.08))
    ring, tube = rng.uniform(0.22, 0.32) * h, rng.uniform(0.04, 0.06)
    half_ring = Manifold.revolve(CrossSection.circle(tube, 16).translate((ring, 0.0)), 24, 180.0)
    # the half ring lies in the xy plane opening towards -y; turn it into the xz plane, bulging +x
    to_side = np.array([[0.0, 1.0, 0.0, float(np.interp(h / 2, zs, r)) - t / 2], [0.0, 0.0, 1.0, 0.0], [1.0, 0.0, 0.0, h / 2]])
    return body + half_ring.transform(to_side)


def _box(rng: np.random.Generator) -> Manifold:
    w, d, h, t = rng.uniform(0.8, 1.2), rng.uniform(0.5, 1.0), rng.uniform(0.4, 0.8), rng.uniform(0.05, 0.08)
    outer = Manifold.cube((w, d, h), center=True)
    inner = Manifold.cube((w - 2 * t, d - 2 * t, h), center=True).translate((0.0, 0.0, t))
    return outer - inner


def _blob(rng: np.random.Generator) -> Manifold:
    sphere = trimesh.creation.icosphere(subdivisions=3)
    dirs = sphere.vertices
    radius = np.ones(len(dirs))
    for freq in (1.5, 3.0):  # smooth star-shaped radial noise: stays embedded while radius > 0
        waves = rng.normal(size=(4, 3))
        phases = rng.uniform(0, 2 * np.pi, size=4)
        radius += rng.uniform(0.06, 0.14) / freq * np.sin(freq * dirs @ waves.T + phases).sum(axis=1) / 2
    stretch = rng.uniform(0.7, 1.3, size=3)
    blob = trimesh.Trimesh(dirs * radius[:, None] * stretch, sphere.faces, process=False)
    return trimesh_to_manifold(blob)


def _wineglass(rng: np.random.Generator) -> Manifold:
    foot, stem, radius = rng.uniform(0.35, 0.5), rng.uniform(0.05, 0.08), rng.uniform(0.35, 0.5)
    z_stem, h, t = rng.uniform(0.5, 0.9), rng.uniform(1.5, 2.0), rng.uniform(0.035, 0.05)
    s = np.linspace(0.0, 1.0, 18)
    zs = z_stem + s * (h - z_stem)
    r_out = stem + (radius - stem) * np.sin(np.pi / 2 * s) ** 0.6
    z_floor = z_stem + 0.12 * (h - z_stem)
    inner = [(r - t, z) for r, z in zip(r_out[::-1], zs[::-1], strict=False) if z > z_floor]
    profile = [
        (0.0, 0.0),
        (foot, 0.0),
        (foot, 0.04),
        (stem, 0.12),
        *zip(r_out.tolist(), zs.tolist(), strict=False),
        *inner,
        (0.0, z_floor),
    ]
    return _revolve(profile)


_BUILDERS: dict[str, tuple[str, Callable[[np.random.Generator], Manifold]]] = {
    "vase": ("Vase", _vase),
    "bowl": ("Bowl", _bowl),
    "mug": ("Mug", _mug),
    "bottle": ("Bottle", _bottle),
    "plate": ("Plate", _plate),
    "box": ("Box", _box),
    "blob": ("Blob", _blob),
    "wineglass": ("WineGlass", _wineglass),
}

#: shape family names accepted by :func:`make_shape`
FAMILIES: tuple[str, ...] = tuple(_BUILDERS)


def category(family: str) -> str:
    """Breaking-Bad-style CamelCase category of a family (``"wineglass"`` -> ``"WineGlass"``)."""
    _check_family(family)
    return _BUILDERS[family][0]


def _check_family(family: str) -> None:
    if family not in _BUILDERS:
        from sare.errors import close_match

        raise SareError(f"unknown shape family '{family}'.{close_match(family, FAMILIES)} Families: {', '.join(FAMILIES)}.")


def normalise(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """Centre the bounding box at the origin and scale its largest side to 1 (a copy)."""
    lo, hi = mesh.bounds
    out = mesh.copy()
    out.vertices = (out.vertices - (lo + hi) / 2) / float(np.max(hi - lo))
    return out


def make_shape(family: str, rng: np.random.Generator) -> trimesh.Trimesh:
    """A random watertight object of ``family`` (see :data:`FAMILIES`), unit-box normalised."""
    _check_family(family)
    mesh = normalise(manifold_to_trimesh(_BUILDERS[family][1](rng)))
    assert mesh.is_watertight and mesh.volume > 0, family
    return mesh
