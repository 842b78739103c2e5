"""A plain folder of fragment files (PLY/OBJ/STL meshes or point clouds) as one instance."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sare.data.formats import DatasetLayoutError, natural_key
from sare.data.mesh_io import SUFFIXES, load_fragment
from sare.data.poses import check_names, read_poses
from sare.fragments import FragmentSet
from sare.interfaces import Reader

GT_FILE = "gt_poses.json"


class FolderReader(Reader):
    """Fragments are the folder's ``*.obj|ply|stl`` files (natural order), named by file stem.

    Poses come from ``gt_poses.json`` in the folder when present (as ``sare data scramble``
    writes), else they are unknown (None).
    """

    TEST_DATA = "folder"

    def __init__(self, path: str):
        self.path = Path(path)
        if not self.path.is_dir():
            raise DatasetLayoutError(f"fragment folder not found: {self.path}")
        self.files = sorted(
            (p for p in self.path.iterdir() if p.is_file() and p.suffix.lower() in SUFFIXES),
            key=lambda p: natural_key(p.name),
        )
        if len(self.files) < 1:
            raise DatasetLayoutError(f"{self.path} holds no fragment files ({', '.join(SUFFIXES)})")

    def items(self) -> list[str]:
        return [self.path.name]

    def read(self, item: str) -> FragmentSet:
        if item != self.path.name:
            raise DatasetLayoutError(f"folder reader of {self.path} has one item '{self.path.name}', not '{item}'")
        fragments = [load_fragment(p) for p in self.files]
        gt = self.path / GT_FILE
        poses = None
        if gt.is_file():
            found = read_poses(gt)
            check_names(found, [p.name for p in self.files], str(gt))
            poses = np.stack([found[p.name] for p in self.files])
        return FragmentSet(name=item, fragments=fragments, poses=poses, meta={"source": str(self.path)})
