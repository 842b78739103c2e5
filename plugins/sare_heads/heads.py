"""The paper's two structural heads (§4.2), trained with BCE next to the flow loss, and a
per-query partner head (an extension: which neighbour each query touches)."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from sare.batch import QueryBatch
from sare.interfaces import Head
from sare.ops.scatter import segment_offsets


def _mlp(width: int, hidden: int, out: int) -> nn.Sequential:
    return nn.Sequential(nn.LayerNorm(width), nn.Linear(width, hidden), nn.GELU(), nn.Linear(hidden, out))


class FractureHead(Head):
    """Per-query logit of lying on a mating fracture region; loss: BCE against ``frac_label``."""

    target = "fracture"

    def __init__(self, width: int, hidden: int = 128, weight: float = 0.01):
        super().__init__()
        self.mlp = _mlp(width, hidden, 1)
        self.weight = weight

    def forward(self, h: Tensor, batch: QueryBatch) -> Tensor:
        return self.mlp(h)[:, 0]

    def loss(self, logits: Tensor, batch: QueryBatch) -> Tensor:
        return batch.object_mean(F.binary_cross_entropy_with_logits(logits, batch.frac_label, reduction="none"))


class ContactHead(Head):
    """Mean-pool tokens per fragment, score every pair symmetrically -> (B, K, K) logits.

    Loss: BCE over the off-diagonal pairs of real fragments against ``contact``; the
    probabilities' diagonal is 0 (the logits' diagonal is untrained and meaningless).
    """

    target = "contact"

    def __init__(self, width: int, hidden: int = 128, weight: float = 0.01):
        super().__init__()
        self.node = _mlp(width, hidden, hidden)
        self.pair = nn.Sequential(nn.Linear(2 * hidden, hidden), nn.GELU(), nn.Linear(hidden, 1))
        self.weight = weight

    def forward(self, h: Tensor, batch: QueryBatch) -> Tensor:
        nodes = self.node(segment_offsets(h, batch.offset_part, reduce="mean"))  # (P, hidden)
        k = int(batch.num_parts.max())
        dense = nodes.new_zeros(batch.num_objects, k, nodes.shape[-1])
        dense[batch.part_obj, batch.part_local] = nodes
        a, b = dense[:, :, None], dense[:, None, :]
        return self.pair(torch.cat([a + b, a * b], -1))[..., 0]  # symmetric by construction

    def probabilities(self, logits: Tensor) -> Tensor:
        """Contact probabilities with a zero diagonal: a fragment is not a pair with itself."""
        eye = torch.eye(logits.shape[-1], dtype=torch.bool, device=logits.device)
        return torch.sigmoid(logits).masked_fill(eye, 0.0)

    def loss(self, logits: Tensor, batch: QueryBatch) -> Tensor:
        mask = pair_mask(batch).to(logits.dtype)
        bce = F.binary_cross_entropy_with_logits(logits, batch.contact, reduction="none") * mask
        return (bce.sum((1, 2)) / mask.sum((1, 2)).clamp_min(1)).mean()


class PartnerHead(Head):
    """Per query, the fragment of its object it touches, or none: logits (N, K + 1) with K = the
    batch's largest fragment count, the last column "none"; a query's own fragment and padding
    columns are masked out. "Not none" is the fracture probability, and the columns tell which
    part of a fracture region mates with which neighbour (what registration needs for K >= 3).

    A query's score for fragment j is how well it matches j's best queries: a soft maximum
    (log-mean-exp) of learned descriptor similarities over j's queries, so mating surfaces
    can be found point to point rather than through one pooled token per fragment.
    Loss: cross-entropy against ``partner``.
    """

    target = "partner"

    def __init__(self, width: int, hidden: int = 128, weight: float = 0.01):
        super().__init__()
        self.query, self.key, self.none = _mlp(width, hidden, hidden), _mlp(width, hidden, hidden), _mlp(width, hidden, 1)
        self.weight = weight

    def forward(self, h: Tensor, batch: QueryBatch) -> Tensor:
        u, v = self.query(h), self.key(h) / h.new_tensor(self.key[-1].out_features) ** 0.5
        scores = u.new_full((len(h), int(batch.num_parts.max())), -1e4)
        obj_end, part_end = batch.offset_obj.tolist(), batch.offset_part.tolist()
        part_obj, part_local = batch.part_obj.tolist(), batch.part_local.tolist()
        sim, q0 = None, 0
        for p, (b, j) in enumerate(zip(part_obj, part_local)):  # objects and their fragments are contiguous
            if j == 0:  # a new object: its query-to-query similarities
                q0 = obj_end[b - 1] if b else 0
                sim = u[q0 : obj_end[b]] @ v[q0 : obj_end[b]].T
            assert sim is not None
            cols = sim[:, (part_end[p - 1] if p else 0) - q0 : part_end[p] - q0]
            scores[q0 : obj_end[b], j] = torch.logsumexp(cols, 1) - math.log(cols.shape[1])
        own = batch.part_local[batch.part]
        scores = scores.scatter(1, own[:, None], -1e4)
        return torch.cat([scores, self.none(h)], -1)

    def probabilities(self, logits: Tensor) -> Tensor:
        return torch.softmax(logits.float(), -1)

    def loss(self, logits: Tensor, batch: QueryBatch) -> Tensor:
        none = logits.shape[-1] - 1
        target = torch.where(batch.partner >= 0, batch.partner, torch.full_like(batch.partner, none))
        return batch.object_mean(F.cross_entropy(logits.float(), target, reduction="none"))


def pair_mask(batch: QueryBatch) -> Tensor:
    """(B, K, K) True for pairs i != j of existing fragments."""
    k = batch.contact.shape[-1]
    idx = torch.arange(k, device=batch.device)
    valid = idx[None, :] < batch.num_parts[:, None]
    return valid[:, :, None] & valid[:, None, :] & (idx[:, None] != idx[None, :])[None]
