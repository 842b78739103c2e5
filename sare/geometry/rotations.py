"""Rotation conventions used by the evaluation: XYZ Euler angles, geodesic angle, random rotations.

All functions take numpy arrays and accept leading batch dimensions ``(..., 3, 3)``.
"""

from __future__ import annotations

import numpy as np


def euler_xyz_deg(R: np.ndarray) -> np.ndarray:
    """Intrinsic XYZ Euler angles in degrees, ``R = Rx(a) @ Ry(b) @ Rz(c)`` -> ``(..., 3) = (a, b, c)``.

    Same convention as pytorch3d ``matrix_to_euler_angles(R, "XYZ")`` (used by GARF's RMSE(R))
    and scipy ``Rotation.as_euler("XYZ")``; b lies in [-90, 90], a and c in (-180, 180].
    """
    R = np.asarray(R, dtype=np.float64)
    a = np.arctan2(-R[..., 1, 2], R[..., 2, 2])
    b = np.arcsin(np.clip(R[..., 0, 2], -1.0, 1.0))
    c = np.arctan2(-R[..., 0, 1], R[..., 0, 0])
    return np.degrees(np.stack([a, b, c], axis=-1))


def euler_wrap_diff_deg(e1: np.ndarray, e2: np.ndarray) -> np.ndarray:
    """Per-component wrap-around difference ``min(|e1-e2|, 360-|e1-e2|)`` of angles in degrees."""
    d = np.abs(np.asarray(e1, dtype=np.float64) - np.asarray(e2, dtype=np.float64)) % 360.0
    return np.minimum(d, 360.0 - d)


def geodesic_deg(R1: np.ndarray, R2: np.ndarray) -> np.ndarray:
    """Angle of ``R1^T R2`` in degrees, in [0, 180].

    Uses ``2 asin(||R1 - R2||_F / (2 sqrt 2))``, which stays accurate for small angles where the
    usual ``acos((tr - 1) / 2)`` loses precision.
    """
    diff = np.asarray(R1, dtype=np.float64) - np.asarray(R2, dtype=np.float64)
    chord = np.sqrt(np.sum(diff**2, axis=(-2, -1))) / (2.0 * np.sqrt(2.0))
    return np.degrees(2.0 * np.arcsin(np.clip(chord, 0.0, 1.0)))


def axis_angle_matrix(axis: np.ndarray, angle_deg: float) -> np.ndarray:
    """Rotation by ``angle_deg`` about ``axis`` (right-hand rule), Rodrigues' formula."""
    k = np.asarray(axis, dtype=np.float64)
    k = k / np.linalg.norm(k)
    th = np.radians(angle_deg)
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(th) * K + (1.0 - np.cos(th)) * (K @ K)


def random_rotation(rng: np.random.Generator, n: int | None = None) -> np.ndarray:
    """Uniformly distributed rotation(s): ``(3, 3)``, or ``(n, 3, 3)`` when ``n`` is given."""
    q = rng.standard_normal((1 if n is None else n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    R = np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=1,
    )
    return R[0] if n is None else R
