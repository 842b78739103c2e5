"""The paper's two structural heads (§4.2), trained with BCE next to the flow loss."""

from __future__ import annotations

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


def pair_mask(batch: QueryBatch) -> Tensor:
    """(B, K, K) True for pairs i != j of existing fragments."""
    k = batch.contact.shape[-1]
    idx = torch.arange(k, device=batch.device)
    valid = idx[None, :] < batch.num_parts[:, None]
    return valid[:, :, None] & valid[:, None, :] & (idx[:, None] != idx[None, :])[None]
