"""Finished evaluations, shared by their inputs across every sweep under one ``run.out``.

Two points of different sweeps (``ablation_encoder``'s pointnet point and ``ablation_layer``'s)
often evaluate the same checkpoint with the same settings. An evaluation is stored once in
``<run.out>/_eval/<key>/`` (hard links to the point's files), where the key hashes the eval
fingerprint (recipe, component code, seed: :func:`sare.stages.fingerprint`) and the checkpoint's
bytes (a forced retraining changes them); a later point with the same key takes those files
instead of evaluating again.
"""

from __future__ import annotations

import functools
import hashlib
import os
import shutil
import uuid
from pathlib import Path

from omegaconf import DictConfig

from sare import stages
from sare.atomic import TMP_SUFFIX
from sare.registry import Registry

#: files of a point dir that are the point's own, not the evaluation's
OWN = ("resolved.yaml", "model.safetensors", "eval_done.json")


def eval_key(recipe: DictConfig, registry: Registry, checkpoint: Path) -> str:
    return hashlib.sha256(f"{stages.fingerprint(recipe, registry)} {file_digest(checkpoint)}".encode()).hexdigest()[:16]


def file_digest(path: Path) -> str:
    stat = path.stat()
    return _file_digest(str(path.resolve()), stat.st_mtime_ns, stat.st_size)


@functools.lru_cache(maxsize=64)
def _file_digest(path: str, mtime_ns: int, size: int) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def entry_dir(run_out: Path, key: str) -> Path:
    return run_out / "_eval" / key


def reuse(entry: Path, point_dir: Path, checkpoint: Path) -> bool:
    """Fill ``point_dir`` from a stored evaluation (False when there is none): its files, a link to
    ``checkpoint`` as the evaluator makes it, and the completion marker last."""
    if not (entry / "eval_done.json").is_file():
        return False
    point_dir.mkdir(parents=True, exist_ok=True)
    shutil.copytree(entry, point_dir, copy_function=_link_or_copy, dirs_exist_ok=True, ignore=lambda d, names: [n for n in names if n in OWN and Path(d) == entry])
    stages._link(checkpoint, point_dir / "model.safetensors")
    tmp = point_dir / f".eval_done.json.{uuid.uuid4().hex}{TMP_SUFFIX}"
    shutil.copyfile(entry / "eval_done.json", tmp)
    os.replace(tmp, point_dir / "eval_done.json")
    return True


def publish(point_dir: Path, entry: Path, replace: bool = False) -> None:
    """Store a finished point's evaluation under ``entry`` (built beside it, then renamed: a
    concurrent run storing the same one leaves the first); ``replace``: over a stored one (a
    forced evaluation)."""
    if not (point_dir / "eval_done.json").is_file():
        return
    if replace and entry.is_dir():
        gone = entry.with_name(f".{entry.name}.{uuid.uuid4().hex}{TMP_SUFFIX}")
        os.replace(entry, gone)
        shutil.rmtree(gone, ignore_errors=True)
    if entry.is_dir():
        return
    entry.parent.mkdir(parents=True, exist_ok=True)
    tmp = entry.with_name(f".{entry.name}.{uuid.uuid4().hex}{TMP_SUFFIX}")
    try:
        shutil.copytree(point_dir, tmp, copy_function=_link_or_copy,
                        ignore=lambda d, names: [n for n in names if (Path(d) == point_dir and n in OWN[:2]) or n.endswith(TMP_SUFFIX)])
        os.replace(tmp, entry)
    except OSError:  # stored meanwhile by another run
        pass
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _link_or_copy(src: str, dst: str) -> None:
    if os.path.exists(dst):
        os.unlink(dst)
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)
