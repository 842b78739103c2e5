import pytest
import torch
import torch.nn.functional as F
from sare_ptv3.attention import SerializedAttention, patch_map
from sare_ptv3.encoder import POINTCEPT_BASE, PTv3Encoder
from sare_ptv3.model import SerializedPooling, SerializedUnpooling, serialize
from sare_ptv3.serialization import ORDERS, decode, encode
from sare_ptv3.sparse_conv import SubMConv3d, kernel_map, neighbour_map, submanifold_conv

from sare.batch import QueryBatch
from sare.errors import ConfigError
from sare.plugins import load_plugins


def make_batch(dense_counts, query_counts, seed=0):
    """One object whose fragments are noisy sphere patches of the given sizes."""
    gen = torch.Generator().manual_seed(seed)

    def sphere(n, centre):
        normal = torch.randn(n, 3, generator=gen)
        normal = normal / normal.norm(dim=1, keepdim=True)
        return normal * 0.3 + centre, normal

    dense, dense_n, query, query_n = [], [], [], []
    for nd, nq in zip(dense_counts, query_counts, strict=True):
        centre = torch.randn(3, generator=gen) * 0.2
        for n, pts, nrm in ((nd, dense, dense_n), (nq, query, query_n)):
            p, q = sphere(n, centre)
            pts.append(p)
            nrm.append(q)
    return QueryBatch.single_object(
        torch.cat(query), torch.cat(query_n), torch.tensor(query_counts), torch.cat(dense), torch.cat(dense_n), torch.tensor(dense_counts)
    )


def random_voxels(side=6, batches=2, fill=0.3, seed=0):
    gen = torch.Generator().manual_seed(seed)
    b, x, y, z = (torch.rand(batches, side, side, side, generator=gen) < fill).nonzero(as_tuple=True)
    return torch.stack([x, y, z], 1), b


@pytest.mark.parametrize("kernel", [3, 5])
def test_sparse_conv_equals_dense_conv3d_and_its_gradient(kernel):
    grid, b = random_voxels()
    x, y, z = grid.unbind(1)
    gen = torch.Generator().manual_seed(1)
    feat = torch.randn(len(grid), 4, dtype=torch.float64, generator=gen, requires_grad=True)
    conv = SubMConv3d(4, 5, kernel, bias=True).double()
    out = conv(feat, grid, b, {})

    feat_d = feat.detach().clone().requires_grad_(True)
    weight_d = conv.weight.detach().clone().requires_grad_(True)
    dense = torch.zeros(2, 6, 6, 6, 4, dtype=torch.float64).index_put((b, x, y, z), feat_d)
    ref = F.conv3d(
        dense.permute(0, 4, 1, 2, 3), weight_d.permute(0, 4, 1, 2, 3), conv.bias, padding=kernel // 2
    )
    ref = ref.permute(0, 2, 3, 4, 1)[b, x, y, z]  # only the active sites: submanifold
    torch.testing.assert_close(out, ref)

    upstream = torch.randn(out.shape, dtype=torch.float64, generator=gen)
    (out * upstream).sum().backward()
    (ref * upstream).sum().backward()
    torch.testing.assert_close(feat.grad, feat_d.grad)
    torch.testing.assert_close(conv.weight.grad, weight_d.grad)


def test_neighbour_map_is_cached_per_indice_key():
    grid, b = random_voxels()
    cache = {}
    conv_a = SubMConv3d(2, 2, 3, indice_key="stage0")
    conv_b = SubMConv3d(2, 2, 3, indice_key="stage0")
    conv_a(torch.randn(len(grid), 2), grid, b, cache)
    kmap = cache["stage0/k3"]
    conv_b(torch.randn(len(grid), 2), grid * 0, b, cache)  # would give another map if rebuilt
    assert cache["stage0/k3"] is kmap and len(cache) == 1
    nbr = neighbour_map(grid, b, 3)
    assert (nbr[:, 13] == torch.arange(len(grid))).all()  # centre offset is the point itself
    assert kmap.centre == 13 and sum(len(rows) for _, rows, _ in kmap.pairs) == int((nbr >= 0).sum()) - len(
        grid
    )


def test_submanifold_conv_is_zero_between_isolated_voxels():
    grid = torch.tensor([[0, 0, 0], [5, 5, 5]])
    kmap = kernel_map(grid, torch.zeros(2, dtype=torch.long), 3)
    assert kmap.pairs == []
    weight = torch.ones(1, 3, 3, 3, 1)
    weight[0, 1, 1, 1, 0] = 2.0
    out = submanifold_conv(torch.tensor([[1.0], [3.0]]), kmap, weight)
    assert out.flatten().tolist() == [2.0, 6.0]


@pytest.mark.parametrize("order", ORDERS)
def test_serialization_codes_are_unique_and_invert(order):
    side, depth = 8, 3
    axis = torch.arange(side)
    grid = torch.stack(torch.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)
    grid = torch.cat([grid, grid])
    batch = torch.repeat_interleave(torch.tensor([0, 1]), side**3)
    code = encode(grid, batch, depth, order)
    assert torch.unique(code).numel() == code.numel()
    back, back_batch = decode(code, depth, order)
    assert torch.equal(back, grid) and torch.equal(back_batch, batch)
    assert (code[batch == 0].max() < code[batch == 1].min()).item()  # batch in the high bits
    # one level coarser: code >> 3 is the code of the parent voxel
    assert torch.equal(code >> 3, encode(grid >> 1, batch, depth - 1, order))
    walk = grid[: side**3][torch.argsort(code[: side**3])]
    steps = (walk[1:] - walk[:-1]).abs().sum(1)
    if order.startswith("hilbert"):
        assert (steps == 1).all()  # a Hilbert curve moves to a face neighbour every step


def test_trans_orders_swap_x_and_y():
    grid = torch.tensor([[1, 0, 0], [0, 1, 0]])
    zeros = torch.zeros(2, dtype=torch.long)
    assert encode(grid, zeros, 1, "z").tolist() == [4, 2]  # x is the most significant bit
    assert encode(grid, zeros, 1, "z-trans").tolist() == [2, 4]


def test_patch_map_keeps_patch_size_for_small_fragments():
    pmap = patch_map(torch.tensor([3, 3, 13]), 4)  # fragments of 3, 0 and 10 points, K = 4
    assert pmap.gather.shape == (4, 4)
    assert pmap.valid.sum(1).tolist() == [3, 4, 4, 4]
    assert pmap.gather[3].tolist() == [9, 10, 11, 12]  # last patch = last K points
    assert torch.equal(pmap.gather.flatten()[pmap.slot], torch.arange(13))


def test_serialized_attention_matches_per_patch_softmax():
    torch.manual_seed(0)
    attn = SerializedAttention(8, 2, patch_size=4).double().eval()
    feat = torch.randn(13, 8, dtype=torch.float64)
    order = torch.randperm(13)
    inverse = torch.argsort(order)
    pmap = patch_map(torch.tensor([3, 13]), 4)
    out = attn(feat, order, inverse, pmap)
    # by hand: serialized position r of fragment (start, n) attends to its own patch
    q, k, v = attn.qkv(feat[order]).reshape(13, 3, 2, 4).unbind(1)
    expected = torch.empty(13, 8, dtype=torch.float64)
    for start, n in ((0, 3), (3, 10)):
        for r in range(n):
            first = min((r // 4) * 4, max(n - 4, 0))
            keys = torch.arange(start + first, start + min(first + 4, n))
            logits = torch.einsum("hc,khc->hk", q[start + r], k[keys]) / 2.0
            expected[start + r] = torch.einsum("hk,khc->hc", logits.softmax(-1), v[keys]).reshape(8)
    torch.testing.assert_close(out, attn.proj(expected[inverse]))


def test_pooling_then_unpooling_restores_point_order():
    torch.manual_seed(0)
    grid, b = random_voxels(side=8, fill=0.4)
    perm = torch.randperm(len(grid))
    grid, b = grid[perm], b[perm]
    b, sort = torch.sort(b, stable=True)
    grid = grid[sort]
    coord = grid.double() + 0.5
    feat = torch.randn(len(grid), 4, dtype=torch.float64)
    pts = serialize(coord, feat, grid, b, 2, ORDERS, shuffle=False)
    pool = SerializedPooling(4, 6, stride=2, shuffle_orders=True).double().eval()
    coarse = pool(pts)
    inv = coarse.pooling_inverse
    # every point maps to the pooled voxel of its parent cell, in its own fragment
    assert torch.equal(coarse.grid_coord[inv], grid >> 1)
    assert torch.equal(coarse.batch[inv], b)
    assert torch.unique(torch.cat([b[:, None], grid >> 1], 1), dim=0).shape[0] == len(coarse.batch)
    for j in (0, 7, len(grid) - 1):  # coordinates are means, features maxima, of the cell
        cell = (inv == inv[j]).nonzero().flatten()
        torch.testing.assert_close(coarse.coord[inv[j]], coord[cell].mean(0))
    torch.testing.assert_close(coarse.feat, pool.act(pool.norm[0](_cell_max(pool.proj(feat), inv))))
    unpool = SerializedUnpooling(6, 4, 3).double().eval()
    fine = unpool(coarse)
    assert fine.coord is coord and fine.grid_coord is grid
    torch.testing.assert_close(fine.feat, unpool.proj_skip(feat) + unpool.proj(coarse.feat)[inv])


def _cell_max(x, inv):
    return torch.stack([x[inv == c].max(0).values for c in range(int(inv.max()) + 1)])


def test_base_config_has_pointcept_parameter_count_and_names():
    with torch.device("meta"):
        enc = PTv3Encoder(**POINTCEPT_BASE)
    params = dict(enc.backbone.named_parameters())
    assert sum(p.numel() for p in params.values()) == 46_166_272
    assert sum(p.numel() for n, p in params.items() if ".cpe.0." in n) == 30_803_904
    assert params["embedding.stem.conv.weight"].shape == (32, 5, 5, 5, 6)
    assert params["enc.enc0.block0.cpe.0.weight"].shape == (32, 3, 3, 3, 32)
    assert params["enc.enc4.block1.attn.qkv.weight"].shape == (1536, 512)
    assert "dec.dec0.up.proj_skip.1.weight" in params and "enc.enc1.down.norm.0.bias" in params
    assert enc.latent_dim == 64


def test_pointcept_state_dict_loads_strictly_and_names_a_bad_key(tmp_path):
    torch.manual_seed(0)
    source = PTv3Encoder()
    state = {f"module.backbone.{k}": v.clone() for k, v in source.backbone.state_dict().items()}
    state["module.seg_head.weight"] = torch.zeros(13, 16)  # segmentor head: ignored
    torch.save({"epoch": 3, "state_dict": state}, tmp_path / "model_best.pth")
    target = PTv3Encoder(weights=str(tmp_path / "model_best.pth"))
    for key, value in source.backbone.state_dict().items():
        assert torch.equal(target.backbone.state_dict()[key], value), key

    from safetensors.torch import save_file

    bad = {k: v.clone() for k, v in source.backbone.state_dict().items()}
    bad["enc.enc1.block0.cpe.0.weight"] = torch.zeros(32, 3, 3, 3, 16)
    save_file(bad, str(tmp_path / "bad.safetensors"))
    with pytest.raises(ConfigError) as info:
        PTv3Encoder().load_pointcept(tmp_path / "bad.safetensors")
    message = str(info.value)
    assert "'enc.enc1.block0.cpe.0.weight'" in message and "(32, 3, 3, 3, 16)" in message
    assert "\n" not in message
    del bad["enc.enc1.block0.cpe.0.weight"]
    with pytest.raises(ConfigError, match="missing 1 keys .first 'enc.enc1.block0.cpe.0.weight'"):
        PTv3Encoder().load_pointcept(bad)


def test_forward_backward_on_fragments_of_very_different_sizes():
    torch.manual_seed(0)
    batch = make_batch([3000, 150, 0], [600, 40, 5])  # the last one has queries only
    enc = load_plugins().registry.build("encoder", {"name": "ptv3", "enc_patch_size": [32, 32, 32]}, key="model.encoder")
    assert isinstance(enc, PTv3Encoder) and enc.backbone.enc["enc0"]["block0"].attn.patch_size == 32
    z = enc(batch)
    assert z.shape == (645, enc.latent_dim) and torch.isfinite(z).all()
    z.square().mean().backward()
    no_grad = [n for n, p in enc.named_parameters() if p.grad is None or not torch.isfinite(p.grad).all()]
    assert not no_grad


def test_eval_latent_depends_only_on_its_own_fragment():
    torch.manual_seed(0)
    enc = PTv3Encoder(order=("hilbert",), enc_patch_size=(16, 16, 16), dec_patch_size=(16, 16)).eval()
    batch = make_batch([800, 60], [200, 8])
    alone = make_batch([800, 60], [200, 8])
    with torch.no_grad():
        together = enc(batch)
        moved = alone
        # change the small fragment only, and make it the one with the larger voxel extent
        moved.dense_coord[800:] *= 4.0
        moved.coord_in[200:] *= 4.0
        shifted = enc(moved)
    torch.testing.assert_close(together[:200], shifted[:200])
    assert not torch.allclose(together[200:], shifted[200:])


def test_frozen_encoder_has_no_gradients_and_stays_in_eval():
    enc = PTv3Encoder(frozen=True)
    enc.train()
    assert not enc.training and not any(p.requires_grad for p in enc.parameters())
    z = enc(make_batch([200], [30]))
    assert not z.requires_grad


def test_bad_configuration_is_a_config_error():
    with pytest.raises(ConfigError, match="stride has 1 entries"):
        load_plugins().registry.build("encoder", {"name": "ptv3", "stride": [2]}, key="model.encoder")
    with pytest.raises(ConfigError, match="not divisible by num_heads"):
        load_plugins().registry.build("encoder", {"name": "ptv3", "enc_num_head": [3, 2, 4]}, key="model.encoder")
