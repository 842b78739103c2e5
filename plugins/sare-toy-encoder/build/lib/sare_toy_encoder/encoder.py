"""A deliberately small encoder: an MLP on each query's position and normal plus the mean of
its fragment's dense samples. It shows the whole encoder contract in a few lines."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from sare.batch import QueryBatch
from sare.interfaces import Encoder
from sare.ops.scatter import segment_offsets


class ToyMLPEncoder(Encoder):
    def __init__(self, latent_dim: int = 32, hidden: int = 64):
        super().__init__()
        self.latent_dim = latent_dim
        self.mlp = nn.Sequential(nn.Linear(9, hidden), nn.GELU(), nn.Linear(hidden, latent_dim))

    def forward(self, batch: QueryBatch) -> Tensor:
        centre = segment_offsets(batch.dense_coord, batch.offset_dense, reduce="mean")[batch.part]
        return self.mlp(torch.cat([batch.coord_in, batch.normal_in, batch.coord_in - centre], -1))
