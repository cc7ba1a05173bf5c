"""The contract of a solver: properties every solver of :data:`torch_constraints.solvers.SOLVERS`
has, tested on each (a solver added to the registry is tested by :class:`TestSolverContract`
without a line here).

A solver ``solver(problem, W0, max_iter=..., progress=None) -> (W, SolveInfo)`` lowers the cost of
every problem of a batch, of eq. (6) (``u_ns``) and of a constraint row alike; reports what it did
in a :class:`~torch_constraints.solvers.SolveInfo` of ``(B,)`` tensors; solves each problem of a
batch as it solves it alone; stays within ``max_iter``; gives finite results with no unknowns
(``K = 0``) and at a minimum; takes a progress description; and finds known minimisers (an
eq. (6) problem of a constant constraint, a weighted and ridged linear least-squares problem).
"""

import pytest
import torch
from tqdm import tqdm

from torch_constraints.learn.residuals import NullSpaceResidual, RowResidual
from torch_constraints.solvers import SOLVERS, BasisLeastSquares, SolveInfo, Solver, make_solver

DT = torch.float64

#: largest difference between a problem solved in a batch and alone (default 1e-12: LM and LBFGS
#: solve every problem with the same operations in a batch as alone)
BATCH_ATOL: dict[str, float] = {}

#: strict xfails: (test, solver) -> (the error, what fails); a fix makes the test pass, and then
#: the entry must go
KNOWN_FAILURES: dict = {}


def iteration_cap(solver, max_iter: int) -> int:
    """Iterations a solve may report for ``max_iter``: a solver that restarts (LBFGS's ``rounds``)
    may take up to ``max_iter`` per round."""
    return max_iter * getattr(solver, "rounds", 1)


# --------------------------------------------------------------------------- problems
def features(B, N, M, g):
    """Positive features ``(B, N, M)`` that sum to one per point (like the normalised RBFs)."""
    beta = torch.rand(B, N, M, dtype=DT, generator=g) + 0.05
    return beta / beta.sum(-1, keepdim=True)


def eq6_problem(seed=0, B=3, N=30, M=4, Q=2, weight=False, ridge=0.0):
    """Eq. (6) of random targets ``U``, and a start ``W0``."""
    g = torch.Generator().manual_seed(seed)
    beta = features(B, N, M, g)
    U = torch.randn(B, N, Q, dtype=DT, generator=g)
    w = (torch.rand(B, N, dtype=DT, generator=g) > 0.2).to(DT) if weight else None
    W0 = torch.randn(B, M, Q, dtype=DT, generator=g)
    return BasisLeastSquares(beta, NullSpaceResidual(U), Q, w, ridge), W0


def row_problem(seed=0, B=3, N=30, M=3, R=3, s=1, objective="eq10"):
    """A constraint row after ``s`` earlier rows (point-wise orthonormal, random), by eq. (10) of
    random ``u_ns`` and ``u_ts``; ``K = R - 1`` angles; a start ``W0``."""
    g = torch.Generator().manual_seed(seed)
    beta = features(B, N, M, g)
    prev = torch.linalg.qr(torch.randn(B, N, R, R, dtype=DT, generator=g))[0][..., :s].transpose(-1, -2)
    ns, ts = torch.randn(B, N, R, dtype=DT, generator=g), torch.randn(B, N, R, dtype=DT, generator=g)
    W0 = torch.randn(B, M, R - 1, dtype=DT, generator=g)
    return BasisLeastSquares(beta, RowResidual(prev, ns, ts, None, objective), R - 1), W0


class LinearResidual:
    """``r_n = A_n z_n - c_n`` (``L`` rows per point), without a closed-form ``linearize``."""

    def __init__(self, A, c):
        self.A, self.c = A, c

    def __call__(self, z, sl):
        return torch.einsum("bnlk,bnk->bnl", self.A[:, sl], z) - self.c[:, sl]

    def subset(self, idx):
        return LinearResidual(self.A[idx], self.c[idx])


def solve(solver, problem, W0, **kw):
    W, info = solver(problem, W0, **kw)
    assert isinstance(info, SolveInfo)
    return W, info


# --------------------------------------------------------------------------- the contract
@pytest.fixture(params=sorted(SOLVERS))
def solver(request):
    """Each solver of the registry with its default settings (``make_solver(name)``)."""
    known = KNOWN_FAILURES.get((request.function.__name__, request.param))
    if known:
        request.applymarker(pytest.mark.xfail(strict=True, raises=known[0], reason=known[1]))
    return make_solver(request.param)


class TestSolverContract:
    def test_is_a_registered_solver(self, solver):
        assert isinstance(solver, Solver)
        assert type(solver) in SOLVERS.values()

    def test_lowers_the_eq6_cost(self, solver):
        """Eq. (6) (:class:`NullSpaceResidual`): every problem ends clearly lower than it starts,
        and the reported cost is the cost of the returned weights."""
        prob, W0 = eq6_problem()
        W, info = solve(solver, prob, W0, max_iter=30)
        c0, c = prob.cost(W0), prob.cost(W)
        assert bool((c < 0.9 * c0).all()), (c, c0)
        torch.testing.assert_close(info.cost, c, rtol=1e-10, atol=0)

    @pytest.mark.parametrize("objective", ["eq10", "eq8"])
    def test_lowers_a_row_cost(self, solver, objective):
        """A constraint row (:class:`RowResidual`, one earlier row, two angles)."""
        prob, W0 = row_problem(objective=objective)
        W, info = solve(solver, prob, W0, max_iter=30)
        c0, c = prob.cost(W0), prob.cost(W)
        assert bool((c < 0.99 * c0).all()), (c, c0)
        torch.testing.assert_close(info.cost, c, rtol=1e-10, atol=0)

    def test_returns_weights_and_solve_info_per_problem(self, solver):
        """``W (B, M, K)`` of ``W0``'s dtype, ``W0`` untouched; ``cost``, ``iterations``,
        ``converged`` of shape ``(B,)``; ``history``: finite costs ``(B,)``, from the start's,
        and the final cost never above the start's."""
        prob, W0 = row_problem(B=4, M=2)
        before = W0.clone()
        W, info = solve(solver, prob, W0, max_iter=10)
        B, M, K = W0.shape
        assert torch.equal(W0, before)
        assert W.shape == (B, M, K) and W.dtype == W0.dtype and bool(torch.isfinite(W).all())
        assert info.cost.shape == (B,) and info.cost.dtype == DT
        assert info.iterations.shape == (B,)
        assert not info.iterations.dtype.is_floating_point and bool((info.iterations >= 0).all())
        assert info.converged.shape == (B,) and info.converged.dtype == torch.bool
        assert isinstance(info.history, list) and len(info.history) >= 1
        for h in info.history:
            assert isinstance(h, torch.Tensor) and h.shape == (B,) and bool(torch.isfinite(h).all())
        torch.testing.assert_close(info.history[0], prob.cost(W0), rtol=1e-12, atol=0)
        assert bool((info.cost <= info.history[0]).all())

    def test_batched_problems_are_solved_as_each_alone(self, solver, request):
        """Problems of a batch (with point weights and a ridge per problem) that stop at different
        iterations each get what they get alone: weights, cost, iterations, convergence."""
        g = torch.Generator().manual_seed(0)
        B, N, M, Q = 6, 30, 3, 2
        beta = features(B, N, M, g)
        W_true = torch.randn(B, M, Q, dtype=DT, generator=g)
        noise = torch.randn(B, N, Q, dtype=DT, generator=g) * torch.linspace(0, 1, B, dtype=DT)[:, None, None]
        U = beta @ W_true + 0.3 * noise
        weight = (torch.rand(B, N, dtype=DT, generator=g) > 0.2).to(DT)
        ridge = torch.tensor([0.0, 1e-3, 0.0, 1e-2, 0.0, 1e-1], dtype=DT)
        prob = BasisLeastSquares(beta, NullSpaceResidual(U), Q, weight, ridge)
        W0 = W_true + 0.5 * torch.randn(B, M, Q, dtype=DT, generator=g)
        W, info = solve(solver, prob, W0, max_iter=40)
        assert len(set(info.iterations.tolist())) > 1  # they stop at different iterations
        atol = BATCH_ATOL.get(request.node.callspec.params["solver"], 1e-12)
        for b in range(B):
            Wb, ib = solve(solver, prob.subset(torch.tensor([b])), W0[b : b + 1], max_iter=40)
            torch.testing.assert_close(Wb[0], W[b], rtol=0, atol=atol)
            torch.testing.assert_close(ib.cost, info.cost[b : b + 1], rtol=1e-12, atol=1e-300)
            assert int(ib.iterations) == int(info.iterations[b])
            assert bool(ib.converged) == bool(info.converged[b])

    @pytest.mark.parametrize("max_iter", [1, 3])
    def test_respects_max_iter(self, solver, max_iter):
        """At most :func:`iteration_cap` iterations reported and one history entry each (and the
        start's); stopped early, the cost is above that of a long solve."""
        prob, W0 = eq6_problem(seed=1)
        cap = iteration_cap(solver, max_iter)
        W, info = solve(solver, prob, W0, max_iter=max_iter)
        assert bool((info.iterations <= cap).all()), (info.iterations, cap)
        assert len(info.history) <= cap + 1
        _, long = solve(solver, prob, W0, max_iter=100)
        assert bool((prob.cost(W) > long.cost * (1 + 1e-6)).all())

    def test_no_unknowns(self, solver):
        """``K = 0`` (a row of ``R = 1``: its one direction is fixed) with a non-zero cost: the
        empty weights, the cost of the start, finite, no error."""
        prob, W0 = row_problem(R=1, s=0)
        assert W0.shape[-1] == 0 and bool((prob.cost(W0) > 0).all())
        W, info = solve(solver, prob, W0, max_iter=10)
        assert W.shape == W0.shape
        torch.testing.assert_close(info.cost, prob.cost(W0), rtol=1e-12, atol=0)
        assert all(bool(torch.isfinite(h).all()) for h in info.history)

    @pytest.mark.parametrize("case", ["exact_fit", "all_zero"])
    def test_at_the_minimum(self, solver, case):
        """Started at a zero of eq. (6) (``u_ns = u`` exactly, or ``u = u_ns = 0`` where the
        residual's normalisation is singular): it stays there, finite, and says converged."""
        g = torch.Generator().manual_seed(2)
        B, N, M, Q = 2, 20, 3, 2
        beta = features(B, N, M, g)
        W_min = (
            torch.randn(B, M, Q, dtype=DT, generator=g) if case == "exact_fit" else beta.new_zeros(B, M, Q)
        )
        prob = BasisLeastSquares(beta, NullSpaceResidual(beta @ W_min), Q)
        assert bool((prob.cost(W_min) == 0).all())
        W, info = solve(solver, prob, W_min, max_iter=10)
        torch.testing.assert_close(W, W_min, rtol=0, atol=1e-12)
        assert bool((info.cost == 0).all())
        assert all(bool(torch.isfinite(h).all()) for h in info.history)
        assert bool(info.converged.all())

    def test_takes_a_progress_description(self, solver):
        """``progress="..."``: the same solve as without (a bar, if any, shows it only), and no
        bar left open."""
        prob, W0 = row_problem(seed=3)
        bars = len(tqdm._instances)
        W1, i1 = solve(solver, prob, W0, max_iter=5, progress="contract: row")
        assert len(tqdm._instances) == bars
        W2, i2 = solve(solver, prob, W0, max_iter=5)
        assert torch.equal(W1, W2) and torch.equal(i1.cost, i2.cost)
        assert torch.equal(i1.iterations, i2.iterations)

    def test_recovers_a_known_eq6_solution(self, solver):
        """A constant constraint of rank 2 in R^3 (a 1-D null space): ``u = A^T b + N pi`` with
        ``pi = W_pi^T beta``, so ``u_ns = N pi = W_true^T beta`` (``W_true = W_pi N``) gives
        eq. (6) = 0; started near ``W_true``, the solver finds it."""
        g = torch.Generator().manual_seed(4)
        B, N, M, Q, S = 2, 30, 4, 3, 2
        beta = features(B, N, M, g)
        A = torch.linalg.qr(torch.randn(B, Q, Q, dtype=DT, generator=g))[0][..., :S].transpose(-1, -2)
        Nm = torch.eye(Q, dtype=DT) - A.transpose(-1, -2) @ A
        W_true = torch.randn(B, M, Q, dtype=DT, generator=g) @ Nm
        U = beta @ W_true + torch.randn(B, N, S, dtype=DT, generator=g) @ A
        prob = BasisLeastSquares(beta, NullSpaceResidual(U), Q)
        assert float(prob.cost(W_true).max()) < 1e-24  # round-off
        W0 = W_true + 0.1 * torch.randn(B, M, Q, dtype=DT, generator=g)
        W, info = solve(solver, prob, W0, max_iter=100)
        torch.testing.assert_close(W, W_true, rtol=0, atol=1e-6)
        assert bool((info.cost <= 1e-12 * prob.cost(W0)).all())

    @pytest.mark.parametrize("ridge_to_mean", [True, False])
    def test_solves_a_linear_least_squares_problem(self, solver, ridge_to_mean):
        """``0.5 sum_n w_n ||A_n W^T beta_n - c_n||^2 + 0.5 ridge ||C W||^2`` (a residual without a
        closed-form Jacobian, several rows per point): the minimiser of the normal equations."""
        g = torch.Generator().manual_seed(5)
        B, N, M, L, K = 3, 30, 3, 2, 3
        beta = features(B, N, M, g)
        A = torch.randn(B, N, L, K, dtype=DT, generator=g)
        c = torch.randn(B, N, L, dtype=DT, generator=g)
        w = torch.rand(B, N, dtype=DT, generator=g)
        ridge = torch.tensor([0.0, 0.1, 1.0], dtype=DT)
        prob = BasisLeastSquares(beta, LinearResidual(A, c), K, w, ridge, ridge_to_mean)
        C = torch.eye(M, dtype=DT) - (1.0 / M if ridge_to_mean else 0.0)
        CtC = torch.kron(C.T @ C, torch.eye(K, dtype=DT))
        W_star = []
        for b in range(B):
            J = (
                torch.einsum("nlk,nm->nlmk", A[b], beta[b]).reshape(N * L, M * K)
                * w[b].sqrt().repeat_interleave(L)[:, None]
            )
            rhs = J.T @ (c[b].reshape(-1) * w[b].sqrt().repeat_interleave(L))
            W_star.append(torch.linalg.solve(J.T @ J + ridge[b] * CtC, rhs).view(M, K))
        W_star = torch.stack(W_star)
        W, info = solve(solver, prob, torch.zeros(B, M, K, dtype=DT), max_iter=100)
        torch.testing.assert_close(W, W_star, rtol=0, atol=1e-5)
        c_star = prob.cost(W_star)
        assert bool((info.cost - c_star <= 1e-10 * (1 + c_star)).all()), (info.cost, c_star)
