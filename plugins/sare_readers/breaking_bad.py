"""Breaking Bad folders: ``data_split/<subset>.<split>.txt`` + ``<object>/fractured_*/piece_*``."""

from __future__ import annotations

from pathlib import Path

from sare.data.formats import DatasetLayoutError, fracture_folders, piece_files, read_split
from sare.data.mesh_io import load_fragment
from sare.fragments import FragmentSet
from sare.interfaces import Reader

from ._common import check_range, filter_parts, identity_poses


class BreakingBadReader(Reader):
    """One item per fracture folder (``everyday/Vase/vase_003/fractured_0``) of the split's objects.

    ``fracture_glob``: comma-separated folder patterns (Breaking Bad's ``fractured_*`` and
    ``mode_*`` are used interchangeably). Pieces are stored in the assembled frame, so poses are
    identity. Fractures outside ``[min_parts, max_parts]`` are skipped (``self.skipped``) with a
    warning; objects listed but absent on disk are in ``self.missing``.
    """

    TEST_DATA = "breaking_bad"  # the conformance tests' layout (tests/test_seams_conformance.py)

    def __init__(
        self,
        root: str,
        subset: str = "everyday",
        split: str = "train",
        min_parts: int = 2,
        max_parts: int = 20,
        fracture_glob: str = "fractured_*,mode_*",
    ):
        check_range(min_parts, max_parts)
        self.root = Path(root)
        patterns = [p.strip() for p in fracture_glob.split(",") if p.strip()]
        objects = read_split(self.root, subset, split)
        self.missing = [o for o in objects if not (self.root / o).is_dir()]
        folders = [f for o in objects for f in fracture_folders(self.root, o, patterns)]
        counts = [(f, len(piece_files(self.root / f))) for f in folders]
        self._items, self.skipped = filter_parts(counts, min_parts, max_parts, f"{self.root} ({subset}.{split})")

    def items(self) -> list[str]:
        return list(self._items)

    def read(self, item: str) -> FragmentSet:
        folder = self.root / item
        if not folder.is_dir():
            raise DatasetLayoutError(f"fracture folder not found: {folder}")
        fragments = [load_fragment(p) for p in piece_files(folder)]
        parts = item.split("/")
        return FragmentSet(
            name=item,
            fragments=fragments,
            poses=identity_poses(len(fragments)),
            meta={"category": parts[1] if len(parts) > 1 else "", "source": str(folder)},
        )
