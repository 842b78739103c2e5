import pytest
import torch

from sare.errors import ConfigError
from sare.ops.scatter import (
    REDUCTIONS,
    resolve_backend,
    scatter,
    segment_csr,
    segment_offsets,
    torch_scatter_available,
)

# segments: [0, 2) -> rows 0,1 ; [2, 2) empty ; [2, 5) -> rows 2,3,4
SRC = torch.tensor([[1.0, -2.0], [3.0, 4.0], [5.0, 0.0], [-1.0, 6.0], [2.0, 3.0]])
INDPTR = torch.tensor([0, 2, 2, 5])
EXPECTED = {
    "sum": [[4.0, 2.0], [0.0, 0.0], [6.0, 9.0]],
    "mean": [[2.0, 1.0], [0.0, 0.0], [2.0, 3.0]],
    "max": [[3.0, 4.0], [0.0, 0.0], [5.0, 6.0]],
    "min": [[1.0, -2.0], [0.0, 0.0], [-1.0, 0.0]],
}
# the same rows as COO: row 1 of the output receives nothing
INDEX = torch.tensor([0, 0, 2, 2, 2])

BACKENDS = ["torch"] + (["torch_scatter"] if torch_scatter_available() else [])


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("reduce", REDUCTIONS)
def test_hand_computed(reduce, backend):
    expected = torch.tensor(EXPECTED[reduce])
    torch.testing.assert_close(segment_csr(SRC, INDPTR, reduce, backend=backend), expected)
    torch.testing.assert_close(segment_offsets(SRC, INDPTR[1:], reduce, backend=backend), expected)
    torch.testing.assert_close(scatter(SRC, INDEX, 3, reduce, backend=backend), expected)


def test_scatter_dim_size_defaults_to_max_index_plus_one():
    out = scatter(torch.ones(3), torch.tensor([0, 3, 3]))
    assert out.tolist() == [1.0, 0.0, 0.0, 2.0]


def test_integer_src_on_torch_backend():
    src = torch.tensor([4, 7, 1, 9])
    assert segment_csr(src, torch.tensor([0, 3, 4]), "max", backend="torch").tolist() == [7, 9]
    assert segment_csr(src, torch.tensor([0, 3, 3, 4]), "min", backend="torch").tolist() == [1, 0, 9]


@pytest.mark.parametrize("reduce", REDUCTIONS)
def test_gradients_flow(reduce):
    src = SRC.clone().requires_grad_(True)
    segment_csr(src, INDPTR, reduce, backend="torch").sum().backward()
    expected = {
        "sum": torch.ones(5, 2),
        "mean": torch.tensor([[0.5] * 2] * 2 + [[1 / 3] * 2] * 3),
        # the arg-max / arg-min of each column within each segment gets the gradient
        "max": torch.tensor([[0.0, 0.0], [1.0, 1.0], [1.0, 0.0], [0.0, 1.0], [0.0, 0.0]]),
        "min": torch.tensor([[1.0, 1.0], [0.0, 0.0], [0.0, 1.0], [1.0, 0.0], [0.0, 0.0]]),
    }[reduce]
    torch.testing.assert_close(src.grad, expected)
    src.grad = None
    scatter(src, INDEX, 3, reduce, backend="torch").sum().backward()
    torch.testing.assert_close(src.grad, expected)


def test_backend_selection(monkeypatch):
    monkeypatch.setenv("SARE_SCATTER_BACKEND", "torch")
    assert resolve_backend() == "torch"
    assert resolve_backend("auto") == ("torch_scatter" if torch_scatter_available() else "torch")
    monkeypatch.setenv("SARE_SCATTER_BACKEND", "cuda")
    with pytest.raises(ConfigError, match="SARE_SCATTER_BACKEND"):
        resolve_backend()
    with pytest.raises(ValueError, match="reduce='prod'"):
        segment_csr(SRC, INDPTR, "prod", backend="torch")


@pytest.mark.skipif(torch_scatter_available(), reason="torch_scatter is installed")
def test_explicit_torch_scatter_without_it_is_a_config_error():
    with pytest.raises(ConfigError, match="torch_scatter is not importable"):
        resolve_backend("torch_scatter")


@pytest.mark.scatter
@pytest.mark.skipif(not torch_scatter_available(), reason="torch_scatter is not installed")
@pytest.mark.parametrize("reduce", REDUCTIONS)
def test_backends_agree_on_random_data(reduce):
    gen = torch.Generator().manual_seed(0)
    counts = torch.randint(0, 6, (40,), generator=gen)
    counts[::7] = 0  # some empty segments
    src = torch.randn(int(counts.sum()), 5, generator=gen, dtype=torch.float64)
    indptr = torch.cat([torch.zeros(1, dtype=torch.long), counts.cumsum(0)])
    index = torch.repeat_interleave(torch.arange(40), counts)
    perm = torch.randperm(src.shape[0], generator=gen)
    for fn, args in (
        (segment_csr, (src, indptr, reduce)),
        (scatter, (src[perm], index[perm], 40, reduce)),
    ):
        grads = []
        outs = []
        for backend in ("torch", "torch_scatter"):
            leaf = args[0].clone().requires_grad_(True)
            out = fn(leaf, *args[1:], backend=backend)
            (out * torch.arange(out.numel(), dtype=out.dtype).view_as(out)).sum().backward()
            outs.append(out.detach())
            grads.append(leaf.grad)
        torch.testing.assert_close(outs[0], outs[1])
        torch.testing.assert_close(grads[0], grads[1])  # random floats: no ties
