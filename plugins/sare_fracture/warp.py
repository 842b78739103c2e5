"""A smooth random displacement field that bends planar cuts into rough fracture surfaces.

``W(x) = x + sum_w a_w u_w sin(k_w d_w . x + phi_w)`` with ``u_w`` perpendicular to ``d_w`` (shear
waves: each wave alone has Jacobian determinant 1). Octave ``o`` has amplitude
``roughness * persistence**o`` and wavenumber ``frequency * lacunarity**o`` (radians per unit
length). ``W`` is a bijection whenever its displacement is a contraction, i.e.
``lipschitz = sum_w a_w k_w < 1``, so a cell complex warped by it still tiles space.
"""

from __future__ import annotations

import numpy as np

PERSISTENCE = 0.35
LACUNARITY = 2.0
WAVES_PER_OCTAVE = 2


def lipschitz_bound(roughness: float, frequency: float, octaves: int) -> float:
    """Upper bound on the displacement's Lipschitz constant (must stay below 1)."""
    per_wave = roughness / np.sqrt(WAVES_PER_OCTAVE)
    return float(sum(WAVES_PER_OCTAVE * per_wave * PERSISTENCE**o * frequency * LACUNARITY**o for o in range(octaves)))


class WarpField:
    """Random shear-wave displacement; ``field(x)`` maps (n, 3) points."""

    def __init__(self, rng: np.random.Generator, roughness: float, frequency: float, octaves: int):
        n = WAVES_PER_OCTAVE * octaves
        octave = np.repeat(np.arange(octaves), WAVES_PER_OCTAVE)
        self.amplitude = roughness / np.sqrt(WAVES_PER_OCTAVE) * PERSISTENCE**octave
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
        return x + (np.sin(arg) * self.amplitude) @ self.displacement
