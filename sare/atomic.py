"""Atomic file writes: a temporary beside the target, given the umask's mode, renamed over it, so a
reader (or an interrupted run) never sees a half-written file. Temporaries end in :data:`TMP_SUFFIX`
(``sare.train.checkpoint.recover_training`` removes what a kill left behind)."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path

from sare.paths import honour_umask

TMP_SUFFIX = ".tmp"


def write_atomically(path: Path, write: Callable[[str], None]) -> None:
    """``write(tmp)`` a temporary beside ``path``, give it the umask's mode (``mkstemp`` makes it
    0600), rename it to ``path``; a failure removes the temporary."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=TMP_SUFFIX)
    os.close(fd)
    try:
        write(tmp)
        honour_umask(tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_text(path: Path, text: str) -> None:
    write_atomically(path, lambda tmp: Path(tmp).write_text(text))


def atomic_write_bytes(path: Path, data: bytes) -> Path:
    write_atomically(path, lambda tmp: Path(tmp).write_bytes(data))
    return Path(path)
