"""HDF5 dataset readers: RPF's layout and GARF's ``pieces`` layout (see :mod:`sare.data.formats`).

The file is opened per call (h5py handles must not cross process forks in data loaders).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from sare.data.formats import DatasetLayoutError
from sare.fragments import Fragment, FragmentSet
from sare.interfaces import Reader

from ._common import check_range, filter_parts, identity_poses


@contextmanager
def _open(path: Path) -> Iterator[Any]:
    import h5py

    if not path.is_file():
        raise DatasetLayoutError(f"HDF5 file not found: {path}")
    try:
        h5 = h5py.File(path, "r")
    except OSError as exc:
        raise DatasetLayoutError(f"cannot open {path} as HDF5 ({str(exc).splitlines()[0]})") from None
    with h5:
        yield h5


def _group(h5: Any, path: Path, key: str) -> Any:
    import h5py

    node = h5.get(key)
    if not isinstance(node, h5py.Group):
        raise DatasetLayoutError(f"{path}: missing group '{key}'")
    return node


def _array(group: Any, path: Path, key: str, dtype: type, required: bool = True) -> np.ndarray | None:
    import h5py

    node = group.get(key)
    if not isinstance(node, h5py.Dataset):
        if required:
            raise DatasetLayoutError(f"{path}: missing dataset '{group.name.lstrip('/')}/{key}'")
        return None
    return np.asarray(node[()], dtype=dtype)


def _strings(node: Any) -> list[str]:
    return [s.decode() if isinstance(s, bytes) else str(s) for s in np.atleast_1d(node[()])]


def _split_keys(h5: Any, path: Path, group: str, split: str) -> list[str]:
    import h5py

    node = h5.get(f"data_split/{group}/{split}")
    if not isinstance(node, h5py.Dataset):
        have = ", ".join(sorted(h5["data_split"].keys())) if isinstance(h5.get("data_split"), h5py.Group) else "none"
        raise DatasetLayoutError(f"{path}: missing split 'data_split/{group}/{split}' (data_split groups: {have})")
    return _strings(node)


def _fragment(group: Any, path: Path, name: str, faces_key: str = "faces") -> Fragment:
    vertices = _array(group, path, "vertices", np.float64)
    faces = _array(group, path, faces_key, np.int64, required=False)
    normals = _array(group, path, "normals", np.float64, required=False)
    return Fragment(name=name, vertices=vertices, faces=faces if faces is not None and len(faces) else None, normals=normals)


class RPFHDF5Reader(Reader):
    """RPF layout: items are the split's keys; parts are the key's sub-groups, sorted lexicographically.

    ``dataset``: the ``data_split/<dataset>`` group (default: the file stem, RPF's convention, or
    the only group there is).
    """

    TEST_DATA = "rpf_hdf5"

    def __init__(self, path: str, split: str = "train", dataset: str = "", min_parts: int = 2, max_parts: int = 64):
        check_range(min_parts, max_parts)
        self.path = Path(path)
        with _open(self.path) as h5:
            groups = list(_group(h5, self.path, "data_split").keys())
            if not dataset:
                dataset = self.path.stem if self.path.stem in groups or len(groups) != 1 else groups[0]
            keys = _split_keys(h5, self.path, dataset, split)
            counts = [(k, len(_group(h5, self.path, k).keys())) for k in keys]
        self.dataset = dataset
        self._items, self.skipped = filter_parts(counts, min_parts, max_parts, f"{self.path} ({dataset}/{split})")

    def items(self) -> list[str]:
        return list(self._items)

    def read(self, item: str) -> FragmentSet:
        with _open(self.path) as h5:
            group = _group(h5, self.path, item)
            fragments = [_fragment(_group(h5, self.path, f"{item}/{p}"), self.path, p) for p in sorted(group.keys())]
        return _fragment_set(item, fragments, {"source": str(self.path)})


class GARFHDF5Reader(Reader):
    """GARF layout: ``<key>/pieces/<k>`` for k = 0..P-1 named by ``pieces_names``; the per-face
    ``shared_faces`` labels (-1 outer, j shared with piece j) go to ``meta["shared_faces"]``.

    ``category``: the ``data_split/<category>`` group; ``"all"`` joins every group.
    """

    TEST_DATA = "garf_hdf5"

    def __init__(self, path: str, category: str = "everyday", split: str = "train", min_parts: int = 2, max_parts: int = 20):
        check_range(min_parts, max_parts)
        self.path = Path(path)
        with _open(self.path) as h5:
            available = sorted(_group(h5, self.path, "data_split").keys())
            groups = available if category == "all" else [category]
            keys = [k for g in groups for k in _split_keys(h5, self.path, g, split)]
            counts = [(k, len(_group(h5, self.path, f"{k}/pieces").keys())) for k in keys]
        self._items, self.skipped = filter_parts(counts, min_parts, max_parts, f"{self.path} ({category}/{split})")

    def items(self) -> list[str]:
        return list(self._items)

    def read(self, item: str) -> FragmentSet:
        with _open(self.path) as h5:
            group = _group(h5, self.path, item)
            pieces = _group(h5, self.path, f"{item}/pieces")
            count = len(pieces.keys())
            names = _strings(group["pieces_names"]) if "pieces_names" in group else [str(k) for k in range(count)]
            if len(names) != count:
                raise DatasetLayoutError(f"{self.path}: '{item}/pieces_names' has {len(names)} names for {count} pieces")
            fragments, shared = [], []
            for k in range(count):
                piece = _group(h5, self.path, f"{item}/pieces/{k}")
                frag = _fragment(piece, self.path, names[k])
                fragments.append(frag)
                label = _array(piece, self.path, "shared_faces", np.int64, required=False)
                n_faces = 0 if frag.faces is None else len(frag.faces)
                shared.append(label if label is not None else np.full(n_faces, -1, dtype=np.int64))
        return _fragment_set(item, fragments, {"source": str(self.path), "shared_faces": shared})


def _fragment_set(item: str, fragments: list[Fragment], meta: dict[str, Any]) -> FragmentSet:
    parts = item.split("/")
    meta = {"category": parts[1] if len(parts) > 1 else "", **meta}
    return FragmentSet(name=item, fragments=fragments, poses=identity_poses(len(fragments)), meta=meta)
