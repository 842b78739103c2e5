"""Datasets of preprocessed objects. Randomness is derived from ``(seed, epoch, index)``, so an
object looks the same however the run is split across processes or resumed."""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from sare.data.preprocess import ObjectSamples, pose_object, sample_object
from sare.data.sample import Sample
from sare.errors import SareError
from sare.fragments import FragmentSet
from sare.interfaces import Allocator, Reader


@dataclass(frozen=True)
class PrepConfig:
    """Per-object preprocessing settings (the ``data`` section of a recipe)."""

    queries: int = 5120
    dense_per_query: int = 4
    min_dense: int = 64
    frac_tau: float | None = None
    contact_min_queries: int = 3
    max_parts: int = 20
    eval_points: int = 5000  # fixed evaluation samples per object (evaluation datasets only; 0: none)


#: ``object_rng`` stream ids, one per independent use of randomness (5 is
#: ``sare.inference.NOISE_STREAM``, 7 also ``sare.registrar_inputs.REGISTRATION_STREAM``)
GEOMETRY_STREAM = 0  # an object's surface samples and queries
TRAIN_POSE_STREAM = 1  # training: the fragments' random poses, per epoch
EVAL_POSE_STREAM = 2  # evaluation: the fragments' fixed poses
TRAIN_NOISE_STREAM = 3  # training: flow noise and time steps, per step
EPOCH_ORDER_STREAM = 4  # training: the order of the objects, per epoch
KNOWN_STREAM = 6  # training: which fragments are marked known, per epoch
VALIDATION_NOISE_STREAM = 7  # validation losses: flow noise and time steps


def object_rng(seed: int, *keys: int) -> np.random.Generator:
    """The generator of one stream (``keys[0]``, a ``*_STREAM`` id) of one object (and step, epoch, ...)."""
    return np.random.default_rng(np.random.SeedSequence([seed, *keys]))


def connected_subset(contact: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Indices of a random connected set of at least two fragments of a (K, K) contact graph:
    a target size drawn from 2..K, grown from a random fragment through random contact edges
    (smaller when the fragment's component is smaller; a lone fragment when it has no contact)."""
    k = len(contact)
    size = int(rng.integers(2, k + 1)) if k >= 2 else 1
    chosen = [int(rng.integers(k))]
    while len(chosen) < size:
        inside = np.zeros(k, bool)
        inside[chosen] = True
        frontier = np.flatnonzero((contact[inside] > 0).any(0) & ~inside)
        if frontier.size == 0:
            break
        chosen.append(int(rng.choice(frontier)))
    return np.array(sorted(chosen), dtype=np.int64)


class FragmentDataset:
    """Wraps a reader; caches each object's sampled geometry, poses it freshly per epoch.

    ``train=True``: random global rotation (if ``global_rotation``), random fragment poses and
    order per epoch; with probability ``known_prob`` a random connected subset of fragments (in
    the ground-truth contact graph) is also marked known (s_i = 1) without being clamped, the
    state SARe-Refine's second pass gives verified fragments. ``train=False``: canonical frame,
    fragment poses fixed per object (seeded).
    """

    def __init__(
        self,
        reader: Reader,
        allocator: Allocator,
        prep: PrepConfig,
        seed: int = 0,
        train: bool = True,
        global_rotation: bool = True,
        limit: int | None = None,
        canonical: str = "none",
        part_rotation: bool = True,
        rotation_axis: str | None = None,
        known_prob: float = 0.0,
    ):
        if not 0.0 <= known_prob <= 1.0:
            raise SareError(f"data.known_prob must lie in [0, 1], got {known_prob}")
        self.reader, self.allocator, self.prep = reader, allocator, prep
        self.known_prob = known_prob
        self.seed, self.train, self.global_rotation, self.canonical = seed, train, global_rotation, canonical
        self.part_rotation, self.rotation_axis = part_rotation, rotation_axis
        items = reader.items()
        self.items = items[:limit] if limit else items
        if not self.items:
            raise SareError("the dataset split is empty: check data.root and data.reader (split files list no objects)")
        self._cache: dict[int, ObjectSamples] = {}

    def __len__(self) -> int:
        return len(self.items)

    def geometry(self, index: int) -> ObjectSamples:
        if index not in self._cache:
            fs: FragmentSet = self.reader.read(self.items[index])
            rng = object_rng(self.seed, GEOMETRY_STREAM, index)
            p = self.prep
            self._cache[index] = sample_object(
                fs, self.allocator, p.queries, rng, p.dense_per_query, p.min_dense, p.frac_tau, p.contact_min_queries, p.max_parts,
                eval_points=0 if self.train else p.eval_points, eval_seed=self.seed,
            )
        return self._cache[index]

    def get(self, index: int, epoch: int = 0) -> Sample:
        obj = self.geometry(index)
        if self.train:
            rng = object_rng(self.seed, TRAIN_POSE_STREAM, epoch, index)
            sample = pose_object(obj, rng, global_rotation=self.global_rotation, rotate_parts=self.part_rotation, shuffle=True,
                                 canonical=self.canonical, rotation_axis=self.rotation_axis)
            known_rng = object_rng(self.seed, KNOWN_STREAM, epoch, index)  # own stream: poses do not change with known_prob
            if self.known_prob > 0 and known_rng.random() < self.known_prob:
                sample.known[connected_subset(sample.contact, known_rng)] = True
            return sample
        return pose_object(obj, object_rng(self.seed, EVAL_POSE_STREAM, index), global_rotation=False, rotate_parts=self.part_rotation, canonical=self.canonical)

    def warm(self) -> int:
        """Preprocess every object once, dropping (with a warning naming it) any that cannot be
        used, so a bad object never stops a run midway; returns how many were skipped."""
        skipped = 0
        for i in range(len(self)):
            try:
                self.geometry(i)
            except SareError as exc:
                warnings.warn(f"skipping {self.items[i]}: {exc}", stacklevel=2)
                skipped += 1
        if skipped:
            self.items = [it for i, it in enumerate(self.items) if i in self._cache]
            self._cache = {new: self._cache[old] for new, old in enumerate(sorted(self._cache))}
        if not self.items:
            raise SareError(f"none of the {skipped} objects of the split can be used (see the warnings above)")
        return skipped
