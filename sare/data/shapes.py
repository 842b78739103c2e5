"""Procedural watertight objects for fracturing: 18 families (:data:`ALL_FAMILIES`).

- revolved vessels: vase, bowl, mug (with a handle), bottle, plate, wineglass; ring (a torus)
- box (open, thin walls); blob (smooth radial noise)
- non-revolved organic: rock (ridged, squashed), branch (bent chain of capsules)
- CSG compositions: bone (shaft + knuckles), figure (stacked primitives), bracket (L with holes)
- thin shells: shell (cut eggshell), pipe (straight or elbow tube)
- flat: cookie (wavy outline), tile (slab with holes and a groove)

:class:`ShapeSpace` picks families and adds random non-uniform scaling and random up axes.
Every family draws its proportions from a numpy ``Generator``; :func:`make_shape` returns a
watertight ``trimesh.Trimesh`` centred at the origin with bounding-box max side 1, like the
unit-box normalisation of Breaking Bad. Solids are built with manifold3d so unions (a mug's
handle) stay manifold.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import trimesh
from manifold3d import CrossSection, Manifold, Mesh64, OpType
from scipy.spatial.transform import Rotation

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


def _radial(rng: np.random.Generator, subdivisions: int, octaves: tuple[float, ...], ridged: bool) -> trimesh.Trimesh:
    """An icosphere pushed in and out by random radial waves (star-shaped, so always embedded)."""
    sphere = trimesh.creation.icosphere(subdivisions=subdivisions)
    dirs = sphere.vertices
    radius = np.ones(len(dirs))
    for freq in octaves:
        waves, phases = rng.normal(size=(4, 3)), rng.uniform(0, 2 * np.pi, size=4)
        wave = np.sin(freq * dirs @ waves.T + phases)
        if ridged:  # sharp crests, rounded troughs
            wave = 1 - 2 * np.abs(wave)
        radius += rng.uniform(0.06, 0.14) / freq * wave.sum(axis=1) / 2
    return trimesh.Trimesh(dirs * np.maximum(radius, 0.3)[:, None], sphere.faces, process=False)


def _rock(rng: np.random.Generator) -> Manifold:
    """Non-revolved organic: a lumpy stone with ridged creases, squashed along random axes."""
    rock = _radial(rng, 3, (1.5, 3.0, 6.0), ridged=True)
    rock.vertices *= rng.uniform(0.5, 1.2, size=3)
    return trimesh_to_manifold(rock)


def _branch(rng: np.random.Generator) -> Manifold:
    """Elongated organic: a bent chain of tapering capsules (hulls of sphere pairs)."""
    n = int(rng.integers(4, 7))
    step = rng.normal(size=3) * 0.3 + np.array([0.0, 0.0, 1.0])
    points, radii = [np.zeros(3)], [rng.uniform(0.12, 0.18)]
    for _ in range(n):
        step = step + rng.normal(scale=0.35, size=3)
        step /= np.linalg.norm(step)
        points.append(points[-1] + step * rng.uniform(0.5, 0.8))
        radii.append(radii[-1] * rng.uniform(0.8, 0.95))
    balls = [Manifold.sphere(r, 16).translate(tuple(p)) for p, r in zip(points, radii)]
    return Manifold.batch_boolean([Manifold.batch_hull([a, b]) for a, b in zip(balls, balls[1:])], OpType.Add)


def _bone(rng: np.random.Generator) -> Manifold:
    """Elongated CSG: a shaft with two knuckled ends (unions of spheres)."""
    length, shaft = rng.uniform(2.0, 3.0), rng.uniform(0.1, 0.16)
    body = Manifold.cylinder(length, shaft, shaft * rng.uniform(0.8, 1.1), 20)
    knob = rng.uniform(1.6, 2.2) * shaft
    for z in (0.0, length):
        for side in (-1, 1):
            body += Manifold.sphere(knob * rng.uniform(0.85, 1.1), 16).translate((side * 0.7 * knob, 0.0, z))
    return body


def _figure(rng: np.random.Generator) -> Manifold:
    """CSG composition: a toy figure of stacked, overlapping primitives (body, head, limbs)."""
    w, h = rng.uniform(0.35, 0.5), rng.uniform(0.6, 0.9)
    parts = [Manifold.cube((w, w * rng.uniform(0.5, 0.8), h), center=True).translate((0.0, 0.0, h / 2))]
    head = rng.uniform(0.18, 0.26)
    parts.append(Manifold.sphere(head, 20).translate((0.0, 0.0, h + 0.8 * head)))
    for side in (-1, 1):
        leg_length = rng.uniform(0.4, 0.6)
        leg = Manifold.cylinder(leg_length, rng.uniform(0.07, 0.1), circular_segments=12)
        parts.append(leg.translate((side * w / 4, 0.0, -0.8 * leg_length)))  # its top 20 % inside the body
        arm = Manifold.cylinder(rng.uniform(0.35, 0.55), rng.uniform(0.05, 0.08), circular_segments=12)
        tilt = side * rng.uniform(100.0, 150.0)
        parts.append(arm.rotate((0.0, tilt, 0.0)).translate((side * w / 2.2, 0.0, 0.85 * h)))
    return Manifold.batch_boolean(parts, OpType.Add)


def _bracket(rng: np.random.Generator) -> Manifold:
    """CSG with differences: an L-shaped angle bracket with drilled holes and a gusset."""
    w, a, b, t = rng.uniform(0.5, 0.8), rng.uniform(0.8, 1.2), rng.uniform(0.6, 1.0), rng.uniform(0.08, 0.14)
    solid = Manifold.cube((a, w, t)) + Manifold.cube((t, w, b))
    gusset = Manifold.hull_points(np.array([[t, 0, t], [a * 0.5, 0, t], [t, 0, b * 0.5], [t, t, t], [a * 0.5, t, t], [t, t, b * 0.5]], dtype=np.float64))
    solid += gusset.translate((0.0, (w - t) / 2, 0.0))
    radius = rng.uniform(0.05, 0.08)
    for x in (0.45 * a, 0.8 * a):
        solid -= Manifold.cylinder(3 * t, radius, circular_segments=16).translate((x, w * rng.uniform(0.25, 0.35), -t))
    hole = Manifold.cylinder(3 * t, radius, circular_segments=16).rotate((0.0, 90.0, 0.0))
    return solid - hole.translate((-t, w * 0.7, 0.7 * b))


def _shell(rng: np.random.Generator) -> Manifold:
    """Non-revolved thin shell: a lumpy, stretched eggshell with its top cut off."""
    outer = _radial(rng, 3, (1.5,), ridged=False)
    outer.vertices *= rng.uniform(0.7, 1.2, size=3)
    thickness = rng.uniform(0.04, 0.06)
    # the inner surface: each vertex moved inwards along its normal (star-shaped, stays inside)
    inner = trimesh.Trimesh(outer.vertices - thickness * outer.vertex_normals, outer.faces, process=False)
    shell = trimesh_to_manifold(outer) - trimesh_to_manifold(inner)
    cut = rng.uniform(0.1, 0.5) * float(outer.bounds[1, 2])
    return shell.trim_by_plane((0.0, 0.0, -1.0), -cut)


def _pipe(rng: np.random.Generator) -> Manifold:
    """Elongated thin shell: a tube, bent into an elbow or left straight."""
    r, t, length = rng.uniform(0.15, 0.25), rng.uniform(0.03, 0.05), rng.uniform(1.5, 2.5)
    ring = CrossSection.circle(r, 20) - CrossSection.circle(r - t, 20)
    if rng.random() < 0.5:
        return Manifold.extrude(ring, length)
    bend = rng.uniform(2.5, 4.0) * r
    elbow = Manifold.revolve(ring.translate((bend, 0.0)), 20, rng.uniform(60.0, 120.0))
    leg = Manifold.extrude(ring, length / 2).rotate((90.0, 0.0, 0.0)).translate((bend, 0.0, 0.0))
    return elbow + leg


def _cookie(rng: np.random.Generator) -> Manifold:
    """Flat, non-revolved: a wavy-outlined disc with a rounded-off thickness."""
    angle = np.linspace(0, 2 * np.pi, 48, endpoint=False)
    radius = 1 + sum(rng.uniform(0.02, 0.08) * np.sin(f * angle + rng.uniform(0, 2 * np.pi)) for f in (2, 3, 5, 7))
    outline = np.column_stack([radius * np.cos(angle), radius * np.sin(angle)]) * rng.uniform(0.7, 1.3, size=2)
    t = rng.uniform(0.08, 0.15)
    return Manifold.extrude(CrossSection([outline]), t, scale_top=(rng.uniform(0.9, 0.97),) * 2)


def _tile(rng: np.random.Generator) -> Manifold:
    """Flat CSG: a rectangular slab with a few through-holes and a groove."""
    a, b, t = rng.uniform(0.8, 1.2), rng.uniform(0.5, 1.0), rng.uniform(0.05, 0.1)
    slab = Manifold.cube((a, b, t), center=True)
    for _ in range(int(rng.integers(1, 4))):
        x, y = rng.uniform(-0.35, 0.35) * a, rng.uniform(-0.3, 0.3) * b
        slab -= Manifold.cylinder(3 * t, rng.uniform(0.04, 0.1), circular_segments=16, center=True).translate((x, y, 0.0))
    groove = Manifold.cube((2 * a, rng.uniform(0.04, 0.08), t), center=True).translate((0.0, rng.uniform(-0.4, 0.4) * b, 0.6 * t))
    return slab - groove


def _ring(rng: np.random.Generator) -> Manifold:
    """A torus of random tube profile (round or flat band)."""
    big, tube = rng.uniform(0.6, 1.0), rng.uniform(0.1, 0.25)
    profile = CrossSection.circle(tube, 16).scale((1.0, rng.uniform(0.6, 2.0)))
    return Manifold.revolve(profile.translate((big, 0.0)), 40)


_BUILDERS: dict[str, tuple[str, Callable[[np.random.Generator], Manifold]]] = {
    "vase": ("Vase", _vase),
    "bowl": ("Bowl", _bowl),
    "mug": ("Mug", _mug),
    "bottle": ("Bottle", _bottle),
    "plate": ("Plate", _plate),
    "box": ("Box", _box),
    "blob": ("Blob", _blob),
    "wineglass": ("WineGlass", _wineglass),
    "rock": ("Rock", _rock),
    "branch": ("Branch", _branch),
    "bone": ("Bone", _bone),
    "figure": ("ToyFigure", _figure),
    "bracket": ("Bracket", _bracket),
    "shell": ("Shell", _shell),
    "pipe": ("Pipe", _pipe),
    "cookie": ("Cookie", _cookie),
    "tile": ("Tile", _tile),
    "ring": ("Ring", _ring),
}

#: every shape family name accepted by :func:`make_shape`
ALL_FAMILIES: tuple[str, ...] = tuple(_BUILDERS)
#: the eight classic families: what ``sare data generate`` draws unless told otherwise
FAMILIES: tuple[str, ...] = ALL_FAMILIES[:8]


def category(family: str) -> str:
    """Breaking-Bad-style CamelCase category of a family (``"wineglass"`` -> ``"WineGlass"``)."""
    _check_family(family)
    return _BUILDERS[family][0]


def _check_family(family: str) -> None:
    if family not in _BUILDERS:
        from sare.errors import close_match

        raise SareError(f"unknown shape family '{family}'.{close_match(family, ALL_FAMILIES)} Families: {', '.join(ALL_FAMILIES)}.")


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


@dataclass(frozen=True)
class ShapeSpace:
    """What ``sare data generate`` draws: object ``i`` is family ``families[i % len(families)]``,
    then (if set) stretched by ``exp(U(-stretch, stretch))`` per axis and turned by a uniformly
    random rotation (``random_up``: its up axis points anywhere), then unit-box normalised."""

    families: tuple[str, ...] = FAMILIES
    stretch: float = 0.0
    random_up: bool = False

    def __post_init__(self) -> None:
        if not self.families:
            raise SareError("shape families: give at least one family")
        for family in self.families:
            _check_family(family)
        if not 0 <= self.stretch <= 2:
            raise SareError(f"shape stretch must be in [0, 2] (a log-scale per axis), got {self.stretch}")

    @classmethod
    def from_node(cls, node: Mapping[str, Any] | None) -> ShapeSpace:
        """From a recipe node ``{families: all | classic | [names], stretch: S, random_up: B}``."""
        node = dict(node or {})
        unknown = set(node) - {"families", "stretch", "random_up"}
        if unknown:
            raise SareError(f"data.generate.shapes: unknown key(s) {', '.join(sorted(unknown))}; use families, stretch, random_up")
        families = node.get("families", "classic")
        named = {"all": ALL_FAMILIES, "classic": FAMILIES}
        if isinstance(families, str):
            families = named[families] if families in named else tuple(f.strip() for f in families.split(","))
        return cls(tuple(families), float(node.get("stretch", 0.0)), bool(node.get("random_up", False)))

    def family(self, index: int) -> str:
        return self.families[index % len(self.families)]

    def draw(self, index: int, rng: np.random.Generator) -> trimesh.Trimesh:
        """Object ``index`` (proportions, then stretch, then rotation, all from ``rng``)."""
        mesh = make_shape(self.family(index), rng)
        if self.stretch == 0 and not self.random_up:
            return mesh
        if self.stretch > 0:
            mesh.vertices = mesh.vertices * np.exp(rng.uniform(-self.stretch, self.stretch, size=3))
        if self.random_up:
            mesh.vertices = mesh.vertices @ Rotation.random(random_state=rng).as_matrix().T
        return normalise(mesh)
