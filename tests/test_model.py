"""SARe-Gen model: ShapeVAE checkpoint compatibility, gradient flow, anchor clamping, and a
real learning test (overfitting one 3-fragment object to PA = 100 %)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from safetensors.torch import save_file

from sare.errors import SareError
from sare.model.build import build_model

TINY = {
    "encoder": {"name": "shapevae", "width": 32, "heads": 2, "num_layers": 1, "embed_dim": 16, "num_freqs": 4, "frozen": False},
    "backbone": {"name": "dit", "width": 48, "num_layers": 2, "heads": 2, "ff_mult": 2, "time_dim": 32, "fourier_freqs": 4},
    "heads": ["fracture", "contact"],
    "head_layer": 1,
    "max_parts": 8,
    "fourier_freqs": 4,
}

# The public Hunyuan3D-2 ShapeVAE encoder keys for one self-attention layer (from the released files).
PUBLIC_KEYS = {
    "encoder.input_proj.weight", "encoder.input_proj.bias",
    "encoder.cross_attn.attn.c_q.weight", "encoder.cross_attn.attn.c_kv.weight",
    "encoder.cross_attn.attn.c_proj.weight", "encoder.cross_attn.attn.c_proj.bias",
    "encoder.cross_attn.attn.attention.q_norm.weight", "encoder.cross_attn.attn.attention.q_norm.bias",
    "encoder.cross_attn.attn.attention.k_norm.weight", "encoder.cross_attn.attn.attention.k_norm.bias",
    *(f"encoder.cross_attn.{ln}.{p}" for ln in ("ln_1", "ln_2", "ln_3") for p in ("weight", "bias")),
    *(f"encoder.cross_attn.mlp.{m}.{p}" for m in ("c_fc", "c_proj") for p in ("weight", "bias")),
    "encoder.self_attn.resblocks.0.attn.c_qkv.weight",
    "encoder.self_attn.resblocks.0.attn.c_proj.weight", "encoder.self_attn.resblocks.0.attn.c_proj.bias",
    *(f"encoder.self_attn.resblocks.0.attn.attention.{n}.{p}" for n in ("q_norm", "k_norm") for p in ("weight", "bias")),
    *(f"encoder.self_attn.resblocks.0.{ln}.{p}" for ln in ("ln_1", "ln_2") for p in ("weight", "bias")),
    *(f"encoder.self_attn.resblocks.0.mlp.{m}.{p}" for m in ("c_fc", "c_proj") for p in ("weight", "bias")),
    "encoder.ln_post.weight", "encoder.ln_post.bias",
    "pre_kl.weight", "pre_kl.bias",
}


def shapevae(registry, **kw):
    return registry.build("encoder", {"name": "shapevae", "width": 64, "heads": 4, "num_layers": 1, "embed_dim": 8, **kw}, key="model.encoder")


def test_shapevae_uses_public_parameter_names(registry):
    assert set(shapevae(registry).state_dict()) == PUBLIC_KEYS


def test_shapevae_checkpoint_loads_and_reproduces_outputs(registry, batch, tmp_path):
    """A released-style fp16 file whose residual branches are zeroed (every ``c_proj`` = 0) makes
    the encoder ``pre_kl(ln_post(input_proj([γ(q), n, 0])))[:embed_dim]``, computed here in numpy
    from Hunyuan3D-2's formulas: Fourier features [x, sin(2^k x), cos(2^k x)] in coordinate-major
    order without π, LayerNorm, and the posterior mean as the first half of ``pre_kl``. So the file's
    tensors must land in the right modules, in both file formats."""
    rng = np.random.default_rng(0)
    shapes = {k: tuple(v.shape) for k, v in shapevae(registry).state_dict().items()}
    state = {k: torch.tensor(rng.normal(0, 0.3, shape), dtype=torch.float16) for k, shape in shapes.items()}
    for key in state:
        if ".c_proj." in key:  # attention and MLP output projections: every residual branch adds 0
            state[key].zero_()
    state["post_kl.weight"] = torch.zeros(4, 8, dtype=torch.float16)  # decoder tensors in full files are ignored
    save_file(state, str(tmp_path / "model.fp16.safetensors"))
    torch.save(state, tmp_path / "model.fp16.ckpt")
    w = {k: v.float().numpy().astype(np.float64) for k, v in state.items()}
    x, n = batch.coord_in.double().numpy(), batch.normal_in.double().numpy()
    proj = (x[:, :, None] * 2.0 ** np.arange(8)).reshape(len(x), -1)  # the released 8 frequencies
    for name in ("model.fp16.safetensors", "model.fp16.ckpt"):
        loaded = shapevae(registry, checkpoint=str(tmp_path / name)).eval()
        feats = np.concatenate([x, np.sin(proj), np.cos(proj), n, np.zeros((len(x), 1))], 1)
        h = feats @ w["encoder.input_proj.weight"].T + w["encoder.input_proj.bias"]
        h = (h - h.mean(1, keepdims=True)) / np.sqrt(h.var(1, keepdims=True) + 1e-5)
        h = h * w["encoder.ln_post.weight"] + w["encoder.ln_post.bias"]
        expected = (h @ w["pre_kl.weight"].T + w["pre_kl.bias"])[:, :8]
        with torch.no_grad():
            got = loaded(batch).double().numpy()
        np.testing.assert_allclose(got, expected, atol=2e-4, rtol=1e-4)
        assert not any(p.requires_grad for p in loaded.parameters()), "the paper's encoder is frozen"


def test_shapevae_rejects_decoder_only_and_permuted_layouts(registry, tmp_path):
    decoder_only = {"post_kl.weight": torch.zeros(64, 8), "transformer.resblocks.0.ln_1.weight": torch.ones(64)}
    save_file(decoder_only, str(tmp_path / "dec.safetensors"))
    with pytest.raises(SareError, match="decoder-only"):
        shapevae(registry, checkpoint=str(tmp_path / "dec.safetensors"))
    good = shapevae(registry).state_dict()
    renamed = {k.replace("c_qkv", "in_proj"): v for k, v in good.items()}  # nn.MultiheadAttention-style names
    save_file(renamed, str(tmp_path / "renamed.safetensors"))
    with pytest.raises(SareError, match="does not match"):
        shapevae(registry, checkpoint=str(tmp_path / "renamed.safetensors"))
    wrong = dict(good)
    wrong["encoder.cross_attn.attn.c_kv.weight"] = torch.zeros(64, 64)
    save_file(wrong, str(tmp_path / "wrong.safetensors"))
    with pytest.raises(SareError, match="c_kv.weight"):
        shapevae(registry, checkpoint=str(tmp_path / "wrong.safetensors"))


def test_cross_attention_packs_kv_head_major(registry):
    from sare_shapevae.blocks import CrossAttention

    attn = CrossAttention(width=8, heads=2, qkv_bias=False, qk_norm=False)
    x, data = torch.randn(1, 3, 8), torch.randn(1, 5, 8)
    out = attn(x, data, None)
    w = attn.c_kv.weight  # rows: head0 [k(4) v(4)], head1 [k(4) v(4)]
    heads = []
    for h in range(2):
        q = attn.c_q(x)[..., 4 * h : 4 * h + 4]
        k = data @ w[8 * h : 8 * h + 4].T
        v = data @ w[8 * h + 4 : 8 * h + 8].T
        heads.append(torch.softmax(q @ k.transpose(1, 2) / 2.0, -1) @ v)
    assert torch.allclose(out, attn.c_proj(torch.cat(heads, -1)), atol=1e-5)


def test_gradients_reach_backbone_heads_and_trainable_encoder(registry, batch):
    model = build_model(TINY, registry)
    g = torch.Generator().manual_seed(0)
    terms = model(batch, torch.randn(batch.num_queries, 3, generator=g), model.sample_t(batch.num_objects, g, batch.device))
    terms["loss"].backward()
    for part in (model.encoder, model.backbone, model.heads["fracture"], model.heads["contact"]):
        assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in part.parameters()), type(part).__name__
    frozen = build_model({**TINY, "encoder": {**TINY["encoder"], "frozen": True}}, registry)
    frozen(batch, torch.randn(batch.num_queries, 3, generator=g), torch.full((batch.num_objects,), 0.5))["loss"].backward()
    assert all(p.grad is None for p in frozen.encoder.parameters())


def test_heads_trained_on_their_own_pass_at_head_time(registry, batch):
    """model.head_time: the head losses come from a pass at that flow time, whatever the flow's t;
    the flow term is unchanged. Without it the heads read the flow pass, so they follow t."""
    noise = torch.randn(batch.num_queries, 3, generator=torch.Generator().manual_seed(0))
    early, late = torch.full((batch.num_objects,), 0.1), torch.full((batch.num_objects,), 0.9)
    shared = build_model(TINY, registry)
    own = build_model({**TINY, "head_time": 1.0}, registry)
    own.load_state_dict(shared.state_dict())
    with torch.no_grad():
        a, b = own(batch, noise, early), own(batch, noise, late)
        c, d = shared(batch, noise, early), shared(batch, noise, late)
        at_one = shared(batch, noise, torch.ones(batch.num_objects))
    for head in ("fracture", "contact"):
        assert torch.equal(a[head], b[head]) and torch.allclose(a[head], at_one[head], atol=1e-6)
        assert not torch.allclose(c[head], d[head])
    assert torch.equal(a["flow"], c["flow"]) and torch.equal(b["flow"], d["flow"])


def test_anchor_never_moves_during_sampling(registry, batch):
    model = build_model(TINY, registry).eval()
    visited = []
    sampler = registry.build("sampler", {"name": "euler", "steps": 5}, key="eval.sampler")
    real = model.backbone.forward

    def spy(x, t, cond, b, layers=()):
        visited.append(x[b.query_mask(b.anchor)].clone())
        return real(x, t, cond, b, layers)

    model.backbone.forward = spy
    pred = model.predict(batch, sampler, torch.randn(batch.num_queries, 3))
    anchor_in = batch.coord_in[batch.query_mask(batch.anchor)]
    assert all(torch.equal(v, anchor_in) for v in visited)
    assert torch.allclose(pred.rotations[batch.anchor], torch.eye(3).expand(batch.num_objects, 3, 3), atol=1e-5)


def test_model_refuses_more_fragments_than_its_limit(registry, batch):
    model = build_model({**TINY, "max_parts": 2}, registry)
    with pytest.raises(ValueError, match="at most 2"):
        model.condition(batch)


STEPS = 800


def test_tiny_model_overfits_one_three_fragment_object(registry):
    """A real learning test: ~1 CPU-minute of training places all three fragments (PA = 100 %)."""
    from conftest import fractured

    from sare.data.preprocess import pose_object, sample_object
    from sare.data.sample import collate, own_frame_points, own_frame_poses
    from sare.eval.metrics import score_object

    torch.manual_seed(0)
    fs = fractured(registry, "box", 3, seed=3, fracturer="voronoi")
    alloc = registry.build("allocator", {"name": "area", "min_per_part": 16}, key="a")
    obj = sample_object(fs, alloc, 64, np.random.default_rng(0), dense_per_query=3)
    sample = pose_object(obj, np.random.default_rng(1))
    batch = collate([sample])
    model = build_model({**TINY, "backbone": {**TINY["backbone"], "width": 64}}, registry)
    opt = torch.optim.AdamW(model.parameters(), lr=3e-3)
    g = torch.Generator().manual_seed(0)
    for _ in range(STEPS):
        terms = model(batch, torch.randn(batch.num_queries, 3, generator=g), model.sample_t(1, g, batch.device))
        opt.zero_grad()
        terms["loss"].backward()
        opt.step()
    model.eval()
    sampler = registry.build("sampler", {"name": "euler", "steps": 20, "rigid_projection": True}, key="eval.sampler")
    pred = model.predict(batch, sampler, torch.randn(batch.num_queries, 3, generator=g))
    poses = own_frame_poses(sample, pred.rotations.double().numpy(), pred.translations.double().numpy())
    gt = own_frame_poses(sample, sample.gt_rel[:, :3, :3], sample.gt_rel[:, :3, 3])
    result = score_object(own_frame_points(sample), poses, gt, anchor=sample.anchor)
    assert result["PA"] == 1.0, result


@pytest.mark.parametrize("prediction", ["x0", "velocity"])
def test_known_fragments_besides_the_anchor_are_supervised(registry, batch, prediction):
    """SARe-Refine marks verified fragments known (s_i = 1) without clamping them. Training sees
    that only with data.known_prob > 0: the anchor alone is hard-clamped, so in x0 mode its outputs
    are masked out of the loss. A known, unclamped fragment's own queries carry loss, and through
    them the known embedding gets gradient, in both prediction modes."""
    from dataclasses import replace

    model = build_model({**TINY, "prediction": prediction}, registry)
    free = int(torch.nonzero(~batch.hard)[0])
    known = batch.known.clone()
    known[free] = True
    marked = replace(batch, known=known)
    g = torch.Generator().manual_seed(0)
    noise, t = torch.randn(batch.num_queries, 3, generator=g), torch.full((batch.num_objects,), 0.5)
    cond = model.condition(marked)
    own = marked.query_mask(torch.arange(len(known)) == free)  # the known, unclamped fragment's queries
    (grad,) = torch.autograd.grad(cond[own].sum(), model.known_embed.weight, retain_graph=True)
    assert grad[1].abs().sum() > 0 and grad[0].abs().sum() == 0, "its tokens carry the known embedding"
    terms = model(marked, noise, t)
    (seen,) = torch.autograd.grad(terms["flow"], model.known_embed.weight)
    assert seen[1].abs().sum() > 0


def test_recipes_that_refine_train_the_known_indicator():
    from pathlib import Path

    from sare.config import load_recipe

    for path in sorted(Path(__file__).parents[1].joinpath("recipes").glob("*.yaml")):
        recipe = load_recipe(path)
        refines = recipe.eval.get("refine") or "eval.refine" in (recipe.get("sweep") or {})
        if refines:
            assert recipe.data.known_prob > 0, f"{path.name} evaluates SARe-Refine but never trains s_i = 1 (data.known_prob)"
