"""The small tensor helpers of torch_constraints._ops equal the torch functions they replace, to
the bit."""

import pytest
import torch


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("n", [1, 2, 3, 4, 5])
def test_sum_last_is_torch_sum_to_the_bit(n, dtype):
    """The solvers' short-row sum equals ``x.sum(-1)`` exactly, on small and large tensors
    (large ones are reduced in parallel chunks), contiguous or not."""
    from torch_constraints._ops import sum_last

    g = torch.Generator().manual_seed(n)
    for shape in [(3, n), (2400, 150, n), (7, 1, n)]:
        x = torch.randn(*shape, generator=g, dtype=torch.float64).to(dtype) * 10 ** torch.randint(
            -8, 8, shape, generator=g
        ).to(dtype)
        for t in (x, x.transpose(0, -2) if x.ndim > 2 else x.T.contiguous().T):
            assert torch.equal(sum_last(t), t.sum(-1))
            assert torch.equal(sum_last(t, keepdim=True), t.sum(-1, keepdim=True))


@pytest.fixture
def two_threads():
    saved = torch.get_num_threads()
    torch.set_num_threads(2)  # the setting under which torch's batched CPU LU is unsafe
    yield
    torch.set_num_threads(saved)


@pytest.mark.parametrize(
    "a_shape, b_shape",
    [
        ((6, 1, 16, 16), (6, 5, 16, 3)),  # trainer: one Gram matrix per problem, several targets
        ((6, 48, 48), (6, 48, 1)),  # policy: one normal matrix per problem
        ((16, 16), (4, 16, 2)),  # one matrix for a batch of right-hand sides
        ((3, 4, 2, 2), (3, 4, 2, 3)),  # point-wise Gram matrices of rows (at most 14: torch's own)
        ((1, 3, 15, 15), (2, 3, 15, 1)),  # A broadcast over a leading batch dimension
    ],
)
def test_linear_solve_is_torch_solve_to_the_bit(two_threads, a_shape, b_shape):
    from torch_constraints._ops import linear_solve

    gen = torch.Generator().manual_seed(0)
    A = torch.randn(a_shape, generator=gen, dtype=torch.float64)
    A = A @ A.transpose(-1, -2) + 0.1 * torch.eye(a_shape[-1], dtype=torch.float64)
    B = torch.randn(b_shape, generator=gen, dtype=torch.float64)
    X = linear_solve(A, B)
    assert X.shape == torch.broadcast_shapes(a_shape[:-2], b_shape[:-2]) + b_shape[-2:]
    assert torch.equal(X, torch.linalg.solve(A, B))


def test_linear_solve_large_batched_systems_with_threads(two_threads):
    # torch.linalg.solve on this batch raised (or hung) with two threads (pytorch#142815)
    from torch_constraints._ops import linear_solve

    gen = torch.Generator().manual_seed(1)
    A = torch.randn(4, 200, 200, generator=gen, dtype=torch.float64)
    A = A @ A.transpose(-1, -2) + 200 * torch.eye(200, dtype=torch.float64)
    B = torch.randn(4, 3, 200, 2, generator=gen, dtype=torch.float64)
    X = linear_solve(A[:, None], B)
    assert (A[:, None] @ X - B).abs().max() < 1e-10
    assert torch.equal(X[1], torch.linalg.solve(A[1], B[1]))
