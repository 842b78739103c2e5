"""Datasets skip unusable objects with a warning naming them, and pose objects reproducibly."""

from __future__ import annotations

import numpy as np
import pytest

from sare.data.dataset import FragmentDataset, PrepConfig
from sare.data.fragments import FragmentSet
from sare.errors import SareError
from sare.interfaces import Reader


class ListReader(Reader):
    def __init__(self, sets: list[FragmentSet]):
        self.sets = {s.name: s for s in sets}

    def items(self) -> list[str]:
        return list(self.sets)

    def read(self, item: str) -> FragmentSet:
        return self.sets[item]


def test_unusable_objects_are_skipped_with_a_warning(registry, objects):
    single = FragmentSet("lonely", objects[0].fragments[:1], np.eye(4)[None])
    alloc = registry.build("allocator", {"name": "area", "min_per_part": 8}, key="data.allocator")
    ds = FragmentDataset(ListReader([objects[0], single, objects[1]]), alloc, PrepConfig(queries=64, dense_per_query=2), train=False)
    with pytest.warns(UserWarning, match="skipping lonely: .*at least 2"):
        assert ds.warm() == 1
    assert ds.items == [objects[0].name, objects[1].name]
    first, again = ds.get(1), ds.get(1)
    assert np.array_equal(first.coord_in, again.coord_in), "eval poses are fixed per object"


def test_a_split_with_no_usable_object_is_an_error(registry, objects):
    single = FragmentSet("lonely", objects[0].fragments[:1], np.eye(4)[None])
    alloc = registry.build("allocator", {"name": "area"}, key="data.allocator")
    ds = FragmentDataset(ListReader([single]), alloc, PrepConfig(queries=64))
    with pytest.warns(UserWarning), pytest.raises(SareError, match="none of the 1 objects"):
        ds.warm()
