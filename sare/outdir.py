"""Output folders written as a whole (``sare data scramble --out``, ``sare assemble --out``).

:func:`staged_dir` holds the folder's lock (:func:`sare.locking.hold`: a second writer waits),
refuses a non-empty folder unless ``force`` (files of an earlier result would mix in: a stale
``gt.glb``, a piece of a larger instance), hands the caller a temporary sibling to fill, and
renames it into place only when everything is written, so a failure leaves nothing behind and a
reader never sees half a result. A symbolic link as the folder is refused: replacing it would
empty the folder it points to.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from sare.errors import SareError
from sare.locking import hold
from sare.paths import check_out_dir


def display(path: str | os.PathLike[str]) -> str:
    """``path`` printable as UTF-8: bytes that are not UTF-8 shown as ``\\xNN``."""
    return os.fsencode(path).decode("utf-8", "backslashreplace")


def check_utf8(path: str | os.PathLike[str], what: str) -> None:
    """A one-line error if ``path`` holds bytes that are not UTF-8 (its name cannot go into a
    JSON key, a GLB node or a figure legend unchanged)."""
    try:
        os.fsdecode(path).encode("utf-8")
    except UnicodeEncodeError:
        raise SareError(f"{what} {display(path)} is not valid UTF-8; rename it with UTF-8 characters only") from None


def check_fresh(out: Path, what: str, force: bool) -> Path:
    """``out`` if it can take a new result: a writable folder path, not a link, empty unless ``force``."""
    check_out_dir(out, what)
    check_utf8(out, what)
    if out.is_symlink():
        raise SareError(f"{what} {out} is a symbolic link (to {os.readlink(out)}); pass the folder itself")
    if out.is_dir() and any(out.iterdir()) and not force:
        raise SareError(f"{what} {out} is not empty (files of an earlier result would mix in); choose an empty folder, or pass --force to replace it")
    return out


@contextmanager
def staged_dir(out: str | os.PathLike[str], what: str = "--out", force: bool = False, lock: str = "output folder") -> Iterator[Path]:
    """Yield an empty temporary sibling of ``out``; on success it replaces ``out`` (see the module)."""
    out = Path(out).absolute()
    check_fresh(out, what, force)
    with hold(out, lock):
        check_fresh(out, what, force)  # again: another writer may have filled it while we waited
        tmp = out.with_name(f".{out.name}.tmp{os.getpid()}")
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        try:
            yield tmp
            old = out.with_name(f".{out.name}.old{os.getpid()}")
            if out.exists():
                os.replace(out, old)
            os.replace(tmp, out)
            shutil.rmtree(old, ignore_errors=True)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
