"""A random displacement field that bends planar cuts into rough fracture surfaces.

``W(x) = x + sum_w a_w u_w f(k_w d_w . x + phi_w)`` with ``u_w`` perpendicular to ``d_w`` (shear
waves: each wave alone has Jacobian determinant 1) and ``f`` a wave profile: ``sine`` (smooth
bends) or ``ridged``, the triangle wave ``(2/pi) arcsin(sin t)`` (piecewise linear: flat facets
meeting at sharp ridges and valleys). Octave ``o`` has amplitude ``roughness * persistence**o``
and wavenumber ``frequency * lacunarity**o`` (radians per unit length). ``W`` is a bijection
whenever its displacement is a contraction, i.e. ``lipschitz = sum_w a_w k_w max|f'| < 1``, so a
cell complex warped by it still tiles space.
"""

from __future__ import annotations

import numpy as np

PERSISTENCE = 0.35
LACUNARITY = 2.0
WAVES_PER_OCTAVE = 2
#: wave profiles and the largest slope of each (|f'| <= slope)
PROFILES: dict[str, float] = {"sine": 1.0, "ridged": 2 / np.pi}


def lipschitz_bound(
    roughness: float, frequency: float, octaves: int, persistence: float = PERSISTENCE, waves: int = WAVES_PER_OCTAVE, profile: str = "sine"
) -> float:
    """Upper bound on the displacement's Lipschitz constant (must stay below 1)."""
    per_wave = roughness / np.sqrt(waves) * PROFILES[profile]
    return float(sum(waves * per_wave * persistence**o * frequency * LACUNARITY**o for o in range(octaves)))


class WarpField:
    """Random shear-wave displacement; ``field(x)`` maps (n, 3) points."""

    def __init__(
        self,
        rng: np.random.Generator,
        roughness: float,
        frequency: float,
        octaves: int,
        persistence: float = PERSISTENCE,
        waves: int = WAVES_PER_OCTAVE,
        profile: str = "sine",
    ):
        n = waves * octaves
        octave = np.repeat(np.arange(octaves), waves)
        self.profile = profile
        self.amplitude = roughness / np.sqrt(waves) * persistence**octave
        self.wavenumber = frequency * LACUNARITY**octave
        d = rng.normal(size=(n, 3))
        self.direction = d / np.linalg.norm(d, axis=1, keepdims=True)
        u = np.cross(self.direction, rng.normal(size=(n, 3)))
        self.displacement = u / np.linalg.norm(u, axis=1, keepdims=True)
        self.phase = rng.uniform(0.0, 2 * np.pi, size=n)

    @property
    def max_displacement(self) -> float:
        return float(self.amplitude.sum())

    def __call__(self, x: np.ndarray) -> np.ndarray:
        arg = x @ (self.direction * self.wavenumber[:, None]).T + self.phase  # (n_points, n_waves)
        wave = np.sin(arg) if self.profile == "sine" else 2 / np.pi * np.arcsin(np.clip(np.sin(arg), -1.0, 1.0))
        return x + (wave * self.amplitude) @ self.displacement
