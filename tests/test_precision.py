"""Mixed precision: autocast dtypes per setting, loss scaling only for fp16, bf16 training close to
fp32 on the same batch, fp16 training resumes bit-identically (its loss scale is checkpointed)."""

from __future__ import annotations

import json
import math

import pytest
import torch
from safetensors.torch import load_file
from test_train import data_root, interrupted_then_resumed, read_csv, recipe  # noqa: F401 (data_root is a fixture)

from sare import stages
from sare.errors import ConfigError
from sare.plugins import load_plugins
from sare.precision import attention, autocast, check_precision, grad_scaler


@pytest.mark.parametrize(("precision", "dtype"), [("fp32", torch.float32), ("bf16", torch.bfloat16), ("fp16", torch.float16)])
def test_autocast_runs_matmuls_in_the_chosen_type_and_keeps_weights_fp32(precision, dtype):
    layer = torch.nn.Linear(8, 4)
    with autocast(precision, "cpu"):
        out = layer(torch.randn(3, 8))
        summed = out.float().sum()
    assert out.dtype == dtype and layer.weight.dtype == torch.float32 and summed.dtype == torch.float32


def test_bf16_attention_backward_on_cpu_runs_in_fp32():
    """With autograd on, bf16 q/k/v are attended in fp32 (output cast back to bf16); without it,
    torch's bf16 kernel runs unchanged."""
    g = torch.Generator().manual_seed(0)
    q, k, v = (torch.randn(2, 3, 17, 8, generator=g) for _ in range(3))
    mask = torch.rand(2, 1, 17, 17, generator=g) > 0.2
    mask[..., 0] = True
    low = [x.bfloat16().requires_grad_() for x in (q, k, v)]
    with torch.autocast("cpu", dtype=torch.bfloat16):  # as in training: autocast must not undo the upcast
        out = attention(*low, attn_mask=mask)
    assert out.dtype == torch.bfloat16
    exact = torch.nn.functional.scaled_dot_product_attention(*(x.detach().float() for x in low), attn_mask=mask)
    assert torch.equal(out, exact.bfloat16())
    out.float().square().sum().backward()
    assert all(x.grad is not None and x.grad.dtype == torch.bfloat16 for x in low)
    with torch.no_grad():
        plain = torch.nn.functional.scaled_dot_product_attention(*low, attn_mask=mask)
        assert torch.equal(attention(*low, attn_mask=mask), plain)
    # fp32 q / k (after an fp32 qk-norm) with bf16 v under autocast: still fp32 inside, bf16 out
    mixed = [q.clone().requires_grad_(), k.clone().requires_grad_(), v.bfloat16().requires_grad_()]
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = attention(*mixed, attn_mask=mask)
    exact = torch.nn.functional.scaled_dot_product_attention(q, k, v.bfloat16().float(), attn_mask=mask)
    assert out.dtype == torch.bfloat16 and torch.equal(out, exact.bfloat16())


def test_grad_scaler_only_for_fp16():
    assert grad_scaler("fp16", "cpu").is_enabled()
    assert not grad_scaler("bf16", "cpu").is_enabled() and not grad_scaler("fp32", "cpu").is_enabled()


def test_unknown_precision_is_one_line_with_a_close_match(data_root, tmp_path):  # noqa: F811
    with pytest.raises(ConfigError, match=r"^train.precision: 'bf61' is not a precision \(fp32, bf16, fp16\). Did you mean 'bf16'\?$"):
        check_precision("bf61", "train.precision")
    with pytest.raises(ConfigError, match="^train.precision: 'fp8'"):
        stages.train_stage(recipe(data_root, "train.precision=fp8"), tmp_path / "bad", load_plugins(), progress=False)


def test_bf16_training_follows_fp32(data_root, tmp_path):  # noqa: F811
    runs = {p: read_csv(stages.train_stage(recipe(data_root, f"train.precision={p}"), tmp_path / p, load_plugins(), progress=False).parent / "metrics.csv")
            for p in ("fp32", "bf16")}
    first = [float(runs[p][0]["loss"]) for p in ("fp32", "bf16")]
    # the same batch, noise and weights at step 1: bf16 (8-bit mantissa) changes the loss by far less than 1 %
    assert first[1] == pytest.approx(first[0], rel=1e-2) and first[1] != first[0]
    last = [float(runs[p][-1]["loss"]) for p in ("fp32", "bf16")]
    assert all(math.isfinite(v) for v in last) and last[1] == pytest.approx(last[0], rel=0.1)


def test_fp16_resume_is_bit_identical_with_its_loss_scale(data_root, tmp_path, monkeypatch):  # noqa: F811
    rec = recipe(data_root, "train.precision=fp16")
    full = load_file(str(stages.train_stage(rec, tmp_path / "full", load_plugins(), progress=False)))
    resumed = load_file(str(interrupted_then_resumed(rec, tmp_path / "resumed", monkeypatch, at=4)))
    assert all(torch.equal(full[k], resumed[k]) for k in full)
    scaler = json.loads((tmp_path / "full" / "checkpoint" / "state.json").read_text())["scaler"]
    assert scaler["scale"] > 1 and all(torch.isfinite(v).all() for v in full.values())


def test_bf16_on_a_gpu_without_bfloat16_is_one_line(monkeypatch):
    """The paper-size recipe asks for bf16; a pre-Ampere GPU gets a one-line error with the fix,
    not torch's error from deep inside the first forward pass."""
    from sare.precision import autocast

    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda *a, **k: False)
    with pytest.raises(ConfigError, match="no bfloat16.*fp16 or fp32"):
        autocast("bf16", "cuda")
    with autocast("bf16", "cpu"):  # CPU autocast has bf16 everywhere
        assert torch.get_autocast_dtype("cpu") == torch.bfloat16
