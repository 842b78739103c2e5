"""Padding-free attention against the padded reference, on ragged batches, forward and backward:
the DiT's part-wise / global attention (sare_dit.segments, also against an explicit per-segment
softmax) and PTv3's patch attention for fragments smaller than a patch."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from sare_dit.segments import Segments, segment_attention
from sare_ptv3.attention import SerializedAttention, patch_map

from sare.data.preprocess import pose_object, sample_object
from sare.data.sample import collate
from sare.errors import ConfigError

# objects of 3, 1 and 4 fragments with unequal sizes; two fragments share a length (a group of 2)
RAGGED = torch.tensor([5, 17, 17, 1, 23, 2, 9, 30, 4]).cumsum(0)
OBJECTS = torch.tensor([39, 62, 107])


def explicit(q, k, v, offset):
    """softmax(q kᵀ / √d) v, one segment at a time."""
    out, start = [], 0
    for end in offset.tolist():
        qs, ks, vs = (x[start:end].transpose(0, 1) for x in (q, k, v))  # (H, n, D)
        weights = torch.softmax(qs @ ks.transpose(1, 2) / q.shape[-1] ** 0.5, -1)
        out.append((weights @ vs).transpose(0, 1))
        start = end
    return torch.cat(out)


def attention_and_grads(backend, offset, q, k, v, weight):
    q, k, v = (x.detach().clone().requires_grad_() for x in (q, k, v))
    out = segment_attention(q, k, v, Segments.build(offset, backend))
    (out * weight).sum().backward()
    return out.detach(), q.grad, k.grad, v.grad


@pytest.mark.parametrize("offset", [RAGGED, OBJECTS], ids=["fragments", "objects"])
def test_padding_free_attention_matches_padded_forward_and_backward(offset):
    n, heads, dim = int(offset[-1]), 3, 8
    q, k, v, weight = torch.randn(4, n, heads, dim).unbind(0)
    reference = attention_and_grads("padded", offset, q, k, v, weight)
    torch.testing.assert_close(reference[0], explicit(q, k, v, offset), atol=1e-5, rtol=0)
    for backend in ("grouped", "jagged"):
        for got, want in zip(attention_and_grads(backend, offset, q, k, v, weight), reference):
            torch.testing.assert_close(got, want, atol=1e-5, rtol=0)


def test_grouped_plan_gathers_equal_lengths_without_padding():
    plan = Segments.build(RAGGED, "grouped")
    assert plan.groups == ((1, 1), (2, 1), (4, 1), (5, 1), (9, 1), (17, 2), (23, 1), (30, 1))
    assert sum(length * count for length, count in plan.groups) == int(RAGGED[-1])
    assert torch.equal(plan.order[plan.inverse], torch.arange(int(RAGGED[-1])))
    assert plan.order[:1].tolist() == [39]  # the 1-token fragment comes first
    equal = Segments.build(torch.tensor([4, 8, 12]), "grouped")
    assert equal.groups == ((4, 3),) and equal.order is None  # objects of one budget: one call, no gather


def ragged_batch(objects, registry):
    """Three objects with different query budgets, their fragments sized by area."""
    alloc = registry.build("allocator", {"name": "area", "min_per_part": 3}, key="test")
    samples = []
    for i, (fs, queries) in enumerate(zip(objects, (40, 23, 57))):
        obj = sample_object(fs, alloc, queries, np.random.default_rng(i), dense_per_query=3)
        samples.append(pose_object(obj, np.random.default_rng([i, 1])))
    return collate(samples)


def test_dit_output_and_gradients_equal_with_and_without_padding(registry, objects):
    batch = ragged_batch(objects, registry)
    counts = torch.diff(batch.offset_part, prepend=torch.zeros(1, dtype=torch.long))
    assert len(set(counts.tolist())) > 3 and len(set(torch.diff(batch.offset_obj, prepend=torch.zeros(1, dtype=torch.long)).tolist())) == 3
    config = {"name": "dit", "width": 32, "num_layers": 2, "heads": 2, "ff_mult": 2, "time_dim": 32, "fourier_freqs": 4}
    padded = registry.build("backbone", {**config, "attention": "padded"}, key="model.backbone")
    x, cond = torch.randn(batch.coord_in.shape), torch.randn(batch.coord_in.shape[0], 32)
    t = torch.tensor([0.3, 0.7, 0.9])
    reference = padded(x, t, cond, batch, layers=(1,))
    reference.velocity.square().sum().backward()
    for backend in ("grouped", "jagged"):
        model = registry.build("backbone", {**config, "attention": backend}, key="model.backbone")
        model.load_state_dict(padded.state_dict())
        out = model(x, t, cond, batch, layers=(1,))
        torch.testing.assert_close(out.velocity, reference.velocity, atol=1e-5, rtol=0)
        torch.testing.assert_close(out.hidden[1], reference.hidden[1], atol=1e-5, rtol=0)
        out.velocity.square().sum().backward()
        for (name, p), ref in zip(model.named_parameters(), padded.parameters()):
            torch.testing.assert_close(p.grad, ref.grad, atol=1e-5, rtol=1e-5, msg=name)


def test_unknown_attention_backend_names_the_options(registry):
    with pytest.raises(ConfigError, match="model.backbone.*auto, grouped, jagged, padded. Did you mean 'grouped'"):
        registry.build("backbone", {"name": "dit", "attention": "grouper"}, key="model.backbone")


def masked_patches(attn, feat, order, inverse, pmap):
    """PTv3 patch attention the padded way: every patch K slots, padded keys masked."""
    h, c = attn.num_heads, attn.channels
    p, k = pmap.gather.shape
    q, key, v = attn.qkv(feat)[order][pmap.gather].reshape(p, k, 3, h, c // h).permute(2, 0, 3, 1, 4).unbind(0)
    out = torch.nn.functional.scaled_dot_product_attention(q, key, v, attn_mask=pmap.valid[:, None, None, :])
    return attn.proj(out.transpose(1, 2).reshape(p * k, c)[pmap.slot][inverse])


def test_ptv3_short_patches_attend_without_padding_like_the_masked_patches():
    attn = SerializedAttention(12, 3, patch_size=16).eval()
    offset = torch.tensor([5, 35, 5, 7, 0, 9, 39]).cumsum(0)  # fragments of these sizes
    pmap = patch_map(offset, 16)
    assert [(n, len(rows)) for n, rows in pmap.groups] == [(5, 2), (7, 1), (9, 1), (16, 6)]
    n = int(offset[-1])
    order = torch.randperm(n)
    inverse = torch.argsort(order)
    feat = torch.randn(n, 12, requires_grad=True)
    weight = torch.randn(n, 12)
    results = []
    for forward in (masked_patches, lambda *a: attn(*a[1:])):
        out = forward(attn, feat, order, inverse, pmap)
        grads = torch.autograd.grad((out * weight).sum(), (feat, attn.qkv.weight))
        results.append((out, *grads))
    for got, want in zip(results[1], results[0]):
        torch.testing.assert_close(got, want, atol=1e-5, rtol=0)
