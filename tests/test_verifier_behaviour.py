"""Every registered verifier, on hand-built slabs of one box: it must keep the edge of a known
contact and reject the edge of a known interpenetration (a result with no edges fails)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from test_verifier import make_batch, moved, slab

from sare.plugins import load_plugins

PLUGINS = load_plugins()


def names() -> list[str]:
    return sorted(PLUGINS.registry.names("verifier"))


@pytest.mark.parametrize("name", names())
def test_keeps_a_known_contact_and_rejects_a_known_interpenetration(name):
    rng = np.random.default_rng(3)
    a, b = slab(0, rng), slab(1, rng)
    batch, coords, frac_prob = make_batch([[a, b], [a, moved(b, -0.12)]], np.random.default_rng(4))
    contact = torch.tensor([[0, 0.9], [0.9, 0]]).expand(2, 2, 2).clone()
    component = PLUGINS.registry.build("verifier", {"name": name}, key="eval.verifier")
    mating, pushed = component.verify(coords, frac_prob, contact, batch)
    assert [(e.first, e.second) for e in mating.edges] == [(0, 1)], "the predicted contact is a candidate edge"
    assert mating.edges[0].kept and sorted(mating.stable) == [0, 1]
    assert [(e.first, e.second) for e in pushed.edges] == [(0, 1)]
    assert not pushed.edges[0].kept and pushed.edges[0].reason and pushed.stable == []
