"""Datasets skip unusable objects with a warning naming them, and pose objects reproducibly."""

from __future__ import annotations

import numpy as np
import pytest

from sare.data.dataset import FragmentDataset, PrepConfig
from sare.errors import SareError
from sare.fragments import FragmentSet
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


def test_connected_subset_follows_contact_edges():
    from sare.data.dataset import connected_subset

    chain = np.zeros((5, 5))  # 0-1-2-3 in a chain, 4 isolated
    for i in range(3):
        chain[i, i + 1] = chain[i + 1, i] = 1
    sizes = set()
    for seed in range(200):
        chosen = connected_subset(chain, np.random.default_rng(seed))
        sizes.add(len(chosen))
        if 4 in chosen:
            assert chosen.tolist() == [4], "an isolated fragment has no neighbour to join"
        else:
            assert chosen.tolist() == list(range(chosen[0], chosen[-1] + 1)), f"not connected on the chain: {chosen}"
    assert {1, 2, 3, 4} <= sizes


def test_training_marks_a_connected_known_subset_without_clamping_it(registry, objects):
    alloc = registry.build("allocator", {"name": "area", "min_per_part": 8}, key="data.allocator")
    prep = PrepConfig(queries=64, dense_per_query=2)
    plain = FragmentDataset(ListReader(objects), alloc, prep, train=True)
    always = FragmentDataset(ListReader(objects), alloc, prep, train=True, known_prob=1.0)
    extra_known = 0
    for epoch in range(6):
        for i in range(len(objects)):
            a, b = plain.get(i, epoch), always.get(i, epoch)
            assert np.array_equal(a.coord_in, b.coord_in) and np.array_equal(a.hard, b.hard), "poses do not depend on known_prob"
            assert a.known.tolist() == a.hard.tolist(), "known_prob=0: only the anchor is known"
            assert np.all(b.known[b.hard]), "the anchor stays known"
            extra = np.flatnonzero(b.known & ~b.hard)
            extra_known += len(extra)
            marked = np.flatnonzero(b.known)
            # the marked set minus the anchor is one connected piece of the GT contact graph, or the anchor's
            sub = b.contact[np.ix_(marked, marked)] > 0
            reach, frontier = {int(np.flatnonzero(b.known & ~b.hard)[0]) if len(extra) else int(b.anchor)}, True
            idx = {int(m): n for n, m in enumerate(marked)}
            while frontier:
                frontier = False
                for m in list(reach):
                    for n in marked[sub[idx[m]]]:
                        if int(n) not in reach:
                            reach.add(int(n))
                            frontier = True
            assert set(extra.tolist()) <= reach
    assert extra_known > 0, "known_prob=1 marks fragments besides the anchor"
    with pytest.raises(SareError, match="known_prob"):
        FragmentDataset(ListReader(objects), alloc, prep, known_prob=1.5)
