"""The flat, offset-packed query batch every model component consumes (DESIGN §4).

B objects, P fragments in total, N queries in total, S dense surface samples in total.
Offsets follow Pointcept: ``offset[i]`` is the *end* index of segment i (a cumulative count),
so segment i spans ``[offset[i-1], offset[i])`` with ``offset[-1] == total``.

Shapes (float tensors are float32):

===================  ==========  ================================================================
field                shape       meaning
===================  ==========  ================================================================
coord_in             (N, 3)      query position in its fragment's input frame (normalised units)
normal_in            (N, 3)      unit normal at the query, input frame
coord_gt             (N, 3)      query position in the assembled frame (zeros when unknown)
part                 (N,)        global fragment index 0..P-1 of each query
offset_obj           (B,)        query offsets per object
offset_part          (P,)        query offsets per fragment
part_obj             (P,)        object index of each fragment
part_local           (P,)        index of the fragment inside its object (0..K_b-1)
part_slot            (P,)        the fragment embedding it gets (default ``part_local``; training
                                 draws distinct slots out of all the model's, so every one is trained)
anchor               (P,)        bool, the anchor fragment (largest query count) of each object
known                (P,)        bool, known-fragment indicator s_i (anchor, pinned, verified)
hard                 (P,)        bool, fragments hard-clamped at their supplied pose during sampling
frac_label           (N,)        float 0/1 fracture-region label (zeros when unknown)
contact              (B, K, K)   float 0/1 contact matrix, padded to K = max K_b
partner              (N,)        long, fragment (index inside its object) each query touches, -1 none
num_parts            (B,)        K_b
scale                (B,)        normalisation scale: dataset units = normalised units * scale
dense_coord          (S, 3)      dense surface samples, input frame (encoder keys/values)
dense_normal         (S, 3)      their normals
offset_dense         (P,)        dense-sample offsets per fragment
===================  ==========  ================================================================

In the assembled frame the anchor sits where it was supplied: for the anchor (and any
hard-clamped fragment) ``coord_gt == coord_in``.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import torch
from torch import Tensor


@dataclass
class QueryBatch:
    coord_in: Tensor
    normal_in: Tensor
    coord_gt: Tensor
    part: Tensor
    offset_obj: Tensor
    offset_part: Tensor
    part_obj: Tensor
    part_local: Tensor
    anchor: Tensor
    known: Tensor
    hard: Tensor
    frac_label: Tensor
    contact: Tensor
    partner: Tensor
    num_parts: Tensor
    scale: Tensor
    dense_coord: Tensor
    dense_normal: Tensor
    offset_dense: Tensor
    part_slot: Tensor | None = None

    @property
    def slots(self) -> Tensor:
        """(P,) each fragment's embedding slot: ``part_slot``, or its index in its object."""
        return self.part_local if self.part_slot is None else self.part_slot

    @classmethod
    def single_object(
        cls, coord_in: Tensor, normal_in: Tensor, query_counts: Tensor, dense_coord: Tensor, dense_normal: Tensor, dense_counts: Tensor
    ) -> QueryBatch:
        """One unlabelled object (no GT, fragment 0 the anchor): for encoders, benchmarks, tests."""
        p, n = int(query_counts.numel()), int(coord_in.shape[0])
        first = torch.arange(p) == 0
        return cls(
            coord_in=coord_in, normal_in=normal_in, coord_gt=torch.zeros_like(coord_in),
            part=torch.repeat_interleave(torch.arange(p), query_counts), offset_obj=torch.tensor([n]),
            offset_part=query_counts.cumsum(0), part_obj=torch.zeros(p, dtype=torch.long), part_local=torch.arange(p),
            anchor=first, known=first.clone(), hard=first.clone(), frac_label=torch.zeros(n), contact=torch.zeros(1, p, p),
            partner=torch.full((n,), -1, dtype=torch.long),
            num_parts=torch.tensor([p]), scale=torch.ones(1), dense_coord=dense_coord, dense_normal=dense_normal,
            offset_dense=dense_counts.cumsum(0),
        )

    @property
    def num_objects(self) -> int:
        return int(self.offset_obj.numel())

    @property
    def num_fragments(self) -> int:
        return int(self.offset_part.numel())

    @property
    def num_queries(self) -> int:
        return int(self.coord_in.shape[0])

    @property
    def device(self) -> torch.device:
        return self.coord_in.device

    def to(self, device: torch.device | str) -> QueryBatch:
        return replace(self, **{f.name: getattr(self, f.name).to(device) for f in fields(self) if getattr(self, f.name) is not None})

    def query_obj(self) -> Tensor:
        """(N,) object index of each query."""
        return self.part_obj[self.part]

    def query_mask(self, part_mask: Tensor) -> Tensor:
        """Broadcast a (P,) fragment mask to the (N,) queries."""
        return part_mask[self.part]

    def part_counts(self) -> Tensor:
        return counts_from_offsets(self.offset_part)

    def obj_counts(self) -> Tensor:
        return counts_from_offsets(self.offset_obj)

    def object_mean(self, values: Tensor) -> Tensor:
        """Mean over objects of the per-object mean of per-query ``values`` (N,)."""
        sums = values.new_zeros(self.num_objects).index_add_(0, self.query_obj(), values)
        return (sums / self.obj_counts().to(values.dtype)).mean()

    def dense_part(self) -> Tensor:
        """(S,) fragment index of each dense sample."""
        return segment_ids(self.offset_dense)


def counts_from_offsets(offset: Tensor) -> Tensor:
    return torch.diff(offset, prepend=offset.new_zeros(1))


def offsets_from_counts(counts: Tensor) -> Tensor:
    return torch.cumsum(counts, 0)


def segment_ids(offset: Tensor) -> Tensor:
    """Segment index of every element: ``[0,0,1,1,1,...]`` from ``offset=[2,5,...]``."""
    counts = counts_from_offsets(offset)
    return torch.repeat_interleave(torch.arange(counts.numel(), device=offset.device), counts)
