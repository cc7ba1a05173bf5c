"""The batched Levenberg–Marquardt solver (torch_constraints.solvers.lm) treats its problems
independently, to the iteration (what every solver must do: test_contract.py)."""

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
