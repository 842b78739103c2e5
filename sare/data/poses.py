"""Per-fragment pose files, shared by ground truth and by any method's predictions.

Format (JSON)::

    {"fragments": [{"name": "piece_0.obj", "transform": [[r00, r01, r02, tx], ..., [0, 0, 0, 1]]}, ...]}

``transform`` is a row-major 4x4 matrix mapping the fragment's own frame into the assembled frame
(``p_assembled = R p + t``). Other top-level keys are kept by readers but ignored.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np

from sare.atomic import atomic_write_text
from sare.errors import SareError

RIGID_TOL = 1e-4


class PoseFileError(SareError):
    """A pose file is missing, malformed, or does not match the fragments."""


def check_rigid(T: np.ndarray, where: str) -> np.ndarray:
    """Return ``T`` as a float64 (4, 4) array or raise :class:`PoseFileError` naming ``where``."""
    try:
        T = np.asarray(T, dtype=np.float64)
    except (TypeError, ValueError):
        T = None
    if T is None or T.shape != (4, 4):
        raise PoseFileError(f"{where}: transform must be a 4x4 list of numbers")
    if not np.all(np.isfinite(T)):
        raise PoseFileError(f"{where}: transform has non-finite entries")
    if np.max(np.abs(T[3] - [0.0, 0.0, 0.0, 1.0])) > 1e-6:
        raise PoseFileError(f"{where}: last row must be [0, 0, 0, 1], got {T[3].tolist()}")
    R = T[:3, :3]
    ortho = float(np.max(np.abs(R.T @ R - np.eye(3))))
    det = float(np.linalg.det(R))
    if ortho > RIGID_TOL or abs(det - 1.0) > RIGID_TOL:
        raise PoseFileError(
            f"{where}: rotation is not rigid (max |R^T R - I| = {ortho:.2g}, det = {det:.6g}; "
            f"tolerance {RIGID_TOL:g}, no scaling or reflection allowed)"
        )
    return T


def read_json(path: Path, what: str) -> object:
    """The content of a JSON file; a missing or malformed one is a one-line :class:`PoseFileError`."""
    if not path.is_file():
        raise PoseFileError(f"{what} not found: {path}")
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise PoseFileError(f"{path}: not valid JSON ({exc})") from None


def read_poses(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read a pose file into ``{name: (4, 4) array}`` in file order, validating every transform."""
    path = Path(path)
    data = read_json(path, "pose file")
    entries = data.get("fragments") if isinstance(data, dict) else None
    if not isinstance(entries, list):
        raise PoseFileError(f'{path}: expected {{"fragments": [{{"name": ..., "transform": 4x4}}, ...]}}')
    if not entries:
        raise PoseFileError(f"{path}: the 'fragments' list is empty; it needs one pose per piece")
    poses: dict[str, np.ndarray] = {}
    for idx, entry in enumerate(entries):
        if not isinstance(entry, dict) or not isinstance(entry.get("name"), str) or "transform" not in entry:
            raise PoseFileError(f"{path}: fragments[{idx}] needs a string 'name' and a 'transform'")
        name = entry["name"]
        if name in poses:
            raise PoseFileError(f"{path}: fragment '{name}' is listed twice")
        poses[name] = check_rigid(entry["transform"], f"{path}: fragment '{name}'")
    return poses


def check_names(poses: Mapping[str, np.ndarray], expected: Iterable[str], source: str) -> None:
    """Raise if ``poses`` does not name exactly the ``expected`` fragments (listing the differences)."""
    expected = list(expected)
    missing = [n for n in expected if n not in poses]
    extra = [n for n in poses if n not in set(expected)]
    if missing or extra:
        parts = []
        if missing:
            parts.append("missing " + ", ".join(missing))
        if extra:
            parts.append("unknown " + ", ".join(extra))
        raise PoseFileError(
            f"{source}: fragment names do not match ({'; '.join(parts)}); expected {', '.join(expected)}"
        )


def write_poses(path: str | os.PathLike, poses: Mapping[str, np.ndarray], **extra: object) -> None:
    """Write ``{name: 4x4}`` atomically (:mod:`sare.atomic`); ``extra`` adds top-level keys."""
    path = Path(path)
    body = {
        **extra,
        "fragments": [
            {"name": name, "transform": check_rigid(T, f"{path}: fragment '{name}'").tolist()}
            for name, T in poses.items()
        ],
    }
    atomic_write_text(path, json.dumps(body, indent=1) + "\n")
