"""Inter-process locks on output folders (a data root, a training directory), with :mod:`filelock`.

``hold(folder)`` locks ``<parent>/.<name>.lock`` (beside the folder, so the folder itself can be
replaced or removed). A second process waits for the first, after one stderr line saying who holds
the lock. A lock whose folder is absent or empty when it is released (a failed first write) is
removed too, so a failure leaves nothing behind. Locks are re-entrant within a process (``data_stage`` and ``generate_dataset`` may both
hold a data root's lock). The lock file names its holder (pid, host, start time, command).
"""

from __future__ import annotations

import os
import socket
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from filelock import FileLock, Timeout


def lock_path(folder: Path) -> Path:
    """The lock file of ``folder``: ``<parent>/.<name>.lock``."""
    folder = Path(folder).absolute()
    return folder.with_name(f".{folder.name}.lock")


@contextmanager
def hold(folder: str | os.PathLike[str], what: str = "folder") -> Iterator[None]:
    """Hold the lock of ``folder`` (waiting, after one line on stderr, while another process has it)."""
    path = lock_path(Path(folder))
    path.parent.mkdir(parents=True, exist_ok=True)
    lock = FileLock(str(path), is_singleton=True)
    try:
        lock.acquire(timeout=0)
    except Timeout:
        print(f"sare: waiting for the {what} {folder}: locked by {_holder(path)} (lock file {path})", file=sys.stderr, flush=True)
        lock.acquire()
    try:
        if lock.lock_counter == 1:
            _write_holder(path)
        yield
    finally:
        lock.release()
        if not lock.is_locked and _empty(Path(folder)):
            path.unlink(missing_ok=True)


def _empty(folder: Path) -> bool:
    try:
        return not folder.is_dir() or not any(folder.iterdir())
    except OSError:
        return False


def _write_holder(path: Path) -> None:
    stamp = time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime())
    with open(path, "w") as fh:  # the lock is on the descriptor filelock holds, not on the content
        fh.write(f"pid {os.getpid()} on {socket.gethostname()} since {stamp}: {' '.join(sys.argv)}\n")


def _holder(path: Path) -> str:
    try:
        return path.read_text().strip() or "another process"
    except OSError:
        return "another process"
