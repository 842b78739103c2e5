"""Output paths: checks made before anything is written (so a bad path is one line naming the flag
or key, not a traceback halfway through the work), and the permissions of what is written."""

from __future__ import annotations

import os
from pathlib import Path

from sare.errors import SareError


def check_out_dir(path: str | os.PathLike[str], what: str) -> Path:
    """``path`` as a Path, if it is (or can be created as) a writable folder; else a one-line error.

    ``what`` names the flag or recipe key (e.g. ``--out``, ``data.root``). Nothing is created.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise SareError(f"{what} {path} is a file, not a folder; choose another path")
    existing = path
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise SareError(f"{what} {path} lies under the file {existing}; choose another path")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise SareError(f"{what} {path}: {existing} is not writable; choose another path")
    return path


def check_out_file(path: str | os.PathLike[str], what: str) -> Path:
    """``path`` as a Path, if a file can be written there; else a one-line error."""
    path = Path(path)
    if path.is_dir():
        raise SareError(f"{what} {path} is a folder; give a file path")
    check_out_dir(path.parent, f"{what} {path}: folder")
    return path


def honour_umask(path: str | os.PathLike[str], directory: bool = False) -> None:
    """Give a ``mkstemp`` / ``mkdtemp`` result (0600 / 0700) the mode the umask gives a new file or folder."""
    mask = os.umask(0)
    os.umask(mask)
    os.chmod(path, (0o777 if directory else 0o666) & ~mask)
