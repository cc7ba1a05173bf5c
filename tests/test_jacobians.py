"""Closed-form Jacobians used by the solvers equal forward-mode autodiff."""

import pytest
import torch

from torch_constraints.learn.residuals import NullSpaceResidual, RowResidual
from torch_constraints.spherical import _products, angles_to_unit, angles_to_unit_jacobian, unit_and_jacobian

DT = torch.float64


def _jvp_jacobian(fn, z):
    cols = []
    for k in range(z.shape[-1]):
        e = torch.zeros_like(z)
        e[..., k] = 1
        cols.append(torch.func.jvp(fn, (z,), (e,))[1])
    return torch.stack(cols, -1)


@pytest.mark.parametrize("K", [1, 2, 3, 5])
def test_spherical_jacobian(K):
    theta = torch.randn(4, 6, K, dtype=DT, generator=torch.Generator().manual_seed(K))
    assert torch.allclose(angles_to_unit_jacobian(theta), _jvp_jacobian(angles_to_unit, theta), atol=1e-13)


@pytest.mark.parametrize("K", [1, 2, 3, 5])
def test_unit_and_jacobian_are_the_separate_functions_to_the_bit(K):
    """One sin/cos evaluation for both (the solvers' path) changes no value; for Q = 2 the
    short form (cos, sin) is the general cumulative product's value exactly."""
    theta = torch.randn(3, 7, K, dtype=DT, generator=torch.Generator().manual_seed(K))
    theta[0, 0] = 0.0  # exact zeros and signs of sine/cosine
    a, J = unit_and_jacobian(theta)
    assert torch.equal(a, angles_to_unit(theta))
    assert torch.equal(J, angles_to_unit_jacobian(theta))
    general = _products(torch.sin(theta), torch.cos(theta), theta.new_ones(*theta.shape[:-1], 1))
    assert torch.equal(a, general)


@pytest.mark.parametrize("R,s", [(2, 0), (3, 0), (3, 1), (4, 2), (5, 1)])
@pytest.mark.parametrize("objective", ["eq10", "eq8"])
def test_row_residual_jacobian(R, s, objective):
    g = torch.Generator().manual_seed(10 * R + s)
    B, N = 2, 9
    prev = torch.linalg.qr(torch.randn(B, N, R, R, dtype=DT, generator=g))[0][..., :s].transpose(-1, -2)
    ns, ts = torch.randn(B, N, R, dtype=DT, generator=g), torch.randn(B, N, R, dtype=DT, generator=g)
    z = torch.randn(B, N, R - 1, dtype=DT, generator=g)
    res = RowResidual(prev, ns, ts, None, objective)
    r, G = res.linearize(z, slice(None))
    assert torch.allclose(r, res(z, slice(None)), atol=1e-14)
    assert torch.allclose(G, _jvp_jacobian(lambda zz: res(zz, slice(None)), z), atol=1e-12)


@pytest.mark.parametrize("R,Q,s", [(3, 3, 0), (3, 3, 1), (4, 3, 1), (6, 4, 2), (2, 5, 0)])
@pytest.mark.parametrize("objective", ["eq10", "eq12"])
def test_feature_row_residual_jacobian(R, Q, s, objective):
    """Alg. 1 (A = Lam Phi): the closed-form derivative of A^+ A equals autodiff while
    A has full row rank (s + 1 <= min(R, Q))."""
    g = torch.Generator().manual_seed(100 * R + 10 * Q + s)
    B, N = 2, 7
    prev = torch.linalg.qr(torch.randn(B, N, R, R, dtype=DT, generator=g))[0][..., :s].transpose(-1, -2)
    Phi = torch.randn(B, N, R, Q, dtype=DT, generator=g)
    ns, ts = torch.randn(B, N, Q, dtype=DT, generator=g), torch.randn(B, N, Q, dtype=DT, generator=g)
    z = torch.randn(B, N, R - 1, dtype=DT, generator=g)
    res = RowResidual(prev, ns, ts, Phi, objective)
    r, G = res.linearize(z, slice(None))
    assert torch.allclose(r, res(z, slice(None)), atol=1e-12)
    assert torch.allclose(G, _jvp_jacobian(lambda zz: res(zz, slice(None)), z), atol=1e-7, rtol=1e-6)


def test_null_space_residual_jacobian():
    g = torch.Generator().manual_seed(3)
    U = torch.randn(2, 11, 3, dtype=DT, generator=g)
    z = torch.randn(2, 11, 3, dtype=DT, generator=g)
    res = NullSpaceResidual(U)
    r, G = res.linearize(z, slice(None))
    assert torch.allclose(r, res(z, slice(None)), atol=1e-14)
    assert torch.allclose(G, _jvp_jacobian(lambda zz: res(zz, slice(None)), z), atol=1e-12)


class _Linear:
    """A residual ``r_n = A_n z_n - c_n`` with ``L`` rows per point (no ``linearize``: the
    solver's forward-mode path gives ``G``)."""

    def __init__(self, A, c):
        self.A, self.c = A, c

    def __call__(self, z, sl):
        return torch.einsum("bnlk,bnk->bnl", self.A[:, sl], z) - self.c[:, sl]


def test_row_residual_chunks_get_their_own_complement():
    """``I - prev^T prev`` is kept for the chunk of points last linearised: other chunks in
    turn get their own (the same values as a fresh residual's)."""
    g = torch.Generator().manual_seed(3)
    B, N, R, s = 2, 9, 4, 2
    prev = torch.linalg.qr(torch.randn(B, N, R, R, dtype=DT, generator=g))[0][..., :s].transpose(-1, -2)
    ns, ts = torch.randn(B, N, R, dtype=DT, generator=g), torch.randn(B, N, R, dtype=DT, generator=g)
    z = torch.randn(B, N, R - 1, dtype=DT, generator=g)
    res = RowResidual(prev, ns, ts, None, "eq10")
    for sl in (slice(0, 4), slice(4, 8), slice(0, 4)):
        r, G = res.linearize(z[:, sl], sl)
        r1, G1 = RowResidual(prev, ns, ts, None, "eq10").linearize(z[:, sl], sl)
        assert torch.equal(r, r1) and torch.equal(G, G1)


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
