"""One preprocessed object (:class:`Sample`), its poses back in the fragments' own frames, and the
packing of samples into a :class:`~sare.batch.QueryBatch`: what the model, the evaluator and
``sare assemble`` read of preprocessing (:mod:`sare.data.preprocess` makes the samples)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from sare.batch import QueryBatch


@dataclass
class Sample:
    """One object ready for collation (normalised units, float32)."""

    name: str
    names: list[str]
    coord_in: np.ndarray
    normal_in: np.ndarray
    coord_gt: np.ndarray
    counts: np.ndarray  # (K,) queries per fragment
    dense_coord: np.ndarray
    dense_normal: np.ndarray
    dense_counts: np.ndarray
    anchor: int
    hard: np.ndarray  # (K,) bool
    known: np.ndarray  # (K,) bool
    frac_label: np.ndarray
    contact: np.ndarray
    scale: float
    partner: np.ndarray  # (N,) fragment (in this sample's order) each query touches, -1 none
    input_rot: np.ndarray  # (K, 3, 3)   q_in = input_rot (p_own - input_center) / scale
    input_center: np.ndarray  # (K, 3)
    gt_rel: np.ndarray | None = None  # (K, 4, 4) normalised q_in -> q_gt
    eval_points: list[np.ndarray] | None = None  # per fragment, own frame, dataset units
    gt_poses: np.ndarray | None = None  # (K, 4, 4) own -> assembled as given (dataset units), None when unknown
    anchor_center: np.ndarray = field(default_factory=lambda: np.zeros(3))  # the anchor's centroid, assembled frame (dataset units)
    global_rotation: np.ndarray = field(default_factory=lambda: np.eye(3))  # the whole object's turn (input frames of pinned fragments)


def own_frame_poses(sample: Sample, rot: np.ndarray, trans: np.ndarray) -> np.ndarray:
    """(K, 4, 4) maps from each fragment's own (file) frame to the assembled frame in dataset units,
    given normalised input->assembled poses ``rot`` (K, 3, 3), ``trans`` (K, 3)."""
    s, center, r_global = sample.scale, sample.anchor_center, sample.global_rotation
    out = np.tile(np.eye(4), (len(rot), 1, 1))
    for i in range(len(rot)):
        r = r_global.T @ rot[i] @ sample.input_rot[i]
        out[i, :3, :3] = r
        out[i, :3, 3] = -r @ sample.input_center[i] + s * (r_global.T @ trans[i]) + center
    return out


def own_frame_points(sample: Sample) -> list[np.ndarray]:
    """Dense samples of each fragment back in its own (file) frame, dataset units."""
    ends = np.cumsum(sample.dense_counts)
    out = []
    for i, (a, e) in enumerate(zip(ends - sample.dense_counts, ends)):
        out.append(sample.dense_coord[a:e].astype(np.float64) @ sample.input_rot[i] * sample.scale + sample.input_center[i])
    return out


def collate(samples: list[Sample]) -> QueryBatch:
    """Pack samples into one flat :class:`QueryBatch`."""
    f32 = lambda xs: torch.from_numpy(np.concatenate(xs).astype(np.float32))  # noqa: E731
    counts = torch.from_numpy(np.concatenate([s.counts for s in samples])).long()
    dense_counts = torch.from_numpy(np.concatenate([s.dense_counts for s in samples])).long()
    ks = [len(s.counts) for s in samples]
    kmax = max(ks)
    contact = torch.zeros(len(samples), kmax, kmax)
    for b, s in enumerate(samples):
        contact[b, : ks[b], : ks[b]] = torch.from_numpy(s.contact)
    anchor = torch.zeros(sum(ks), dtype=torch.bool)
    starts = np.cumsum([0, *ks[:-1]])
    anchor[torch.as_tensor(starts + np.array([s.anchor for s in samples]))] = True
    return QueryBatch(
        coord_in=f32([s.coord_in for s in samples]),
        normal_in=f32([s.normal_in for s in samples]),
        coord_gt=f32([s.coord_gt for s in samples]),
        part=torch.repeat_interleave(torch.arange(counts.numel()), counts),
        offset_obj=torch.cumsum(torch.tensor([int(s.counts.sum()) for s in samples]), 0),
        offset_part=torch.cumsum(counts, 0),
        part_obj=torch.repeat_interleave(torch.arange(len(samples)), torch.tensor(ks)),
        part_local=torch.cat([torch.arange(k) for k in ks]),
        anchor=anchor,
        known=torch.from_numpy(np.concatenate([s.known for s in samples])),
        hard=torch.from_numpy(np.concatenate([s.hard for s in samples])),
        frac_label=f32([s.frac_label for s in samples]),
        contact=contact,
        partner=torch.from_numpy(np.concatenate([s.partner for s in samples])).long(),
        num_parts=torch.tensor(ks),
        scale=torch.tensor([s.scale for s in samples], dtype=torch.float32),
        dense_coord=f32([s.dense_coord for s in samples]),
        dense_normal=f32([s.dense_normal for s in samples]),
        offset_dense=torch.cumsum(dense_counts, 0),
    )
