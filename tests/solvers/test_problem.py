"""The least-squares problem of the solvers (torch_constraints.solvers.problem): cost, gradient
and Gauss–Newton matrix of ``linearize`` against the explicitly formed Jacobian."""

import pytest
import torch

from torch_constraints.learn.residuals import NullSpaceResidual
from torch_constraints.solvers import BasisLeastSquares

DT = torch.float64


def test_linearize_into_a_given_array_is_the_same(monkeypatch):
    """``linearize(W, out=H)``: the Gauss–Newton matrix written into ``H`` (the LM loop reuses
    its arrays) equals a fresh one, to the bit, in one chunk and in several; stale values in
    ``H`` do not leak into a sum over chunks."""
    from torch_constraints import solvers

    g = torch.Generator().manual_seed(3)
    B, N, M, Q = 3, 50, 4, 2
    beta = torch.rand(B, N, M, dtype=DT, generator=g)
    U = torch.randn(B, N, Q, dtype=DT, generator=g)
    W = torch.randn(B, M, Q, dtype=DT, generator=g)
    mask = (torch.rand(B, N, generator=g) > 0.2).to(DT)
    prob = BasisLeastSquares(beta, NullSpaceResidual(U), Q, weight=mask)
    for chunk_bytes in (solvers.problem._CHUNK_BYTES, 4000):  # one chunk; then a few points per chunk
        monkeypatch.setattr(solvers.problem, "_CHUNK_BYTES", chunk_bytes)
        cost, grad, H = prob.linearize(W)
        out = torch.full((B, M * Q, M * Q), 123.0, dtype=DT)
        cost2, grad2, H2 = prob.linearize(W, out=out)
        assert H2.data_ptr() == out.data_ptr()
        assert torch.equal(H, H2) and torch.equal(cost, cost2) and torch.equal(grad, grad2)
    assert len(list(prob._chunks())) > 1


class _Linear:
    """A residual ``r_n = A_n z_n - c_n`` with ``L`` rows per point (no ``linearize``: the
    solver's forward-mode path gives ``G``)."""

    def __init__(self, A, c):
        self.A, self.c = A, c

    def __call__(self, z, sl):
        return torch.einsum("bnlk,bnk->bnl", self.A[:, sl], z) - self.c[:, sl]


@pytest.mark.parametrize("L,K", [(1, 2), (2, 3), (3, 3), (5, 2)])
@pytest.mark.parametrize("split", ["none", "blocks", "chunks", "chunks_only"])
def test_gauss_newton_matrix_is_explicit_jacobian_product(L, K, split, monkeypatch):
    """``linearize`` gives cost, ``J^T r`` and ``J^T J`` of the explicitly formed stacked
    Jacobian, for every assembly path (L = 1, L <= K, L > K; one broadcast or blocks of
    problems) and when points are split into chunks (tiny budgets)."""
    from torch_constraints import solvers

    if split.startswith("chunks"):
        monkeypatch.setattr(solvers.problem, "_CHUNK_BYTES", 2000)
    if split in ("blocks", "chunks"):  # else the few small problems take the one broadcast
        monkeypatch.setattr(solvers.problem, "_BLOCK_BYTES", 500)
    g = torch.Generator().manual_seed(7 * L + K)
    B, N, M = 3, 13, 4
    beta = torch.rand(B, N, M, dtype=DT, generator=g)
    A = torch.randn(B, N, L, K, dtype=DT, generator=g)
    c = torch.randn(B, N, L, dtype=DT, generator=g)
    weight = torch.rand(B, N, dtype=DT, generator=g)
    W = torch.randn(B, M, K, dtype=DT, generator=g)
    prob = solvers.BasisLeastSquares(beta, _Linear(A, c), K, weight)
    assert (len(list(prob._chunks())) > 1) == split.startswith("chunks")
    cost, grad, H = prob.linearize(W)
    for b in range(B):

        def r_b(w, b=b):
            z = beta[b] @ w.view(M, K)
            r = torch.einsum("nlk,nk->nl", A[b], z) - c[b]
            return (r * weight[b, :, None].sqrt()).flatten()

        J = torch.autograd.functional.jacobian(r_b, W[b].flatten())
        r = r_b(W[b].flatten())
        assert torch.allclose(cost[b], 0.5 * r.square().sum(), rtol=1e-13)
        assert torch.allclose(grad[b], J.T @ r, rtol=1e-12, atol=1e-12)
        assert torch.allclose(H[b], J.T @ J, rtol=1e-12, atol=1e-12)
