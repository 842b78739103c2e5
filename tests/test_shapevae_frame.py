"""The ShapeVAE encoder's input frame: ``box`` gives each fragment Hunyuan3D-2's training
normalisation (bbox-centred, longest side 2 * 0.9999), so pretrained weights see coordinates in
their range whatever the object's size."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch
from sare_shapevae.encoder import BOX_HALF_SIDE, ShapeVAEEncoder

from sare.model.packing import Padding


def _encoder(frame: str) -> ShapeVAEEncoder:
    torch.manual_seed(0)
    return ShapeVAEEncoder(width=32, heads=2, num_layers=1, embed_dim=16, num_freqs=4, frozen=True, frame=frame).eval()


def _scaled(batch, factor: float):
    return replace(batch, coord_in=batch.coord_in * factor, dense_coord=batch.dense_coord * factor)


def test_box_frame_puts_every_fragment_in_hunyuans_box(batch):
    coord, dense = _encoder("box")._frame(batch, Padding.from_offsets(batch.offset_dense))
    ends = batch.offset_dense.tolist()
    for a, e in zip([0, *ends[:-1]], ends):
        low, high = dense[a:e].amin(0), dense[a:e].amax(0)
        assert torch.allclose((low + high) / 2, torch.zeros(3), atol=1e-5)
        assert float((high - low).max()) == pytest.approx(2 * BOX_HALF_SIDE, rel=1e-5)
    assert float(coord.abs().max()) <= BOX_HALF_SIDE * 1.05  # queries lie on the same surfaces


def test_box_frame_latents_do_not_change_with_the_objects_size(batch):
    box, obj = _encoder("box"), _encoder("object")
    with torch.no_grad():
        assert torch.allclose(box(_scaled(batch, 100.0)), box(batch), atol=1e-4)
        assert not torch.allclose(obj(_scaled(batch, 100.0)), obj(batch), atol=1e-2)


def test_unknown_frame_is_refused():
    with pytest.raises(ValueError, match="frame must be one of object, box"):
        ShapeVAEEncoder(width=32, heads=2, num_layers=1, embed_dim=16, num_freqs=4, frame="unit")
