"""The batched Levenberg–Marquardt solver treats its problems independently."""

import torch

from torch_constraints.learn.residuals import NullSpaceResidual
from torch_constraints.solvers import BasisLeastSquares, levenberg_marquardt

DT = torch.float64


def test_lm_batched_equals_each_problem_alone():
    """Problems that converge at different iterations (the solver then iterates on a shrinking
    working set, discarding the steps of converged members) reach exactly the iterates and
    iteration counts they reach alone."""
    g = torch.Generator().manual_seed(0)
    B, N, M, Q = 12, 40, 5, 2
    beta = torch.rand(B, N, M, dtype=DT, generator=g)
    beta = beta / beta.sum(-1, keepdim=True)
    W_true = torch.randn(B, M, Q, dtype=DT, generator=g)
    noise = torch.randn(B, N, Q, dtype=DT, generator=g) * torch.linspace(0, 1, B)[:, None, None]
    U = beta @ W_true + 0.3 * noise
    W0 = W_true + 0.5 * torch.randn(B, M, Q, dtype=DT, generator=g)
    prob = BasisLeastSquares(beta, NullSpaceResidual(U), Q)
    W, info = levenberg_marquardt(prob, W0, max_iter=60)
    assert len(set(info.iterations.tolist())) > 3  # convergence spread over iterations
    for b in range(B):
        Wb, ib = levenberg_marquardt(prob.subset(torch.tensor([b])), W0[b : b + 1], max_iter=60)
        assert int(ib.iterations) == int(info.iterations[b])
        assert torch.allclose(Wb[0], W[b], rtol=0, atol=1e-12)
        assert torch.allclose(ib.cost, info.cost[b : b + 1], rtol=1e-12, atol=0)
        assert bool(ib.converged) == bool(info.converged[b])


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
