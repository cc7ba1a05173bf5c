"""The per-point residuals of learning (torch_constraints.learn.residuals): their closed-form
Jacobians equal forward-mode autodiff, and the one-row projection equals the matmuls."""

import pytest
import torch
from helpers import jvp_jacobian

from torch_constraints.learn.residuals import NullSpaceResidual, RowResidual

DT = torch.float64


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
    assert torch.allclose(G, jvp_jacobian(lambda zz: res(zz, slice(None)), z), atol=1e-12)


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
    assert torch.allclose(G, jvp_jacobian(lambda zz: res(zz, slice(None)), z), atol=1e-7, rtol=1e-6)


def test_null_space_residual_jacobian():
    g = torch.Generator().manual_seed(3)
    U = torch.randn(2, 11, 3, dtype=DT, generator=g)
    z = torch.randn(2, 11, 3, dtype=DT, generator=g)
    res = NullSpaceResidual(U)
    r, G = res.linearize(z, slice(None))
    assert torch.allclose(r, res(z, slice(None)), atol=1e-14)
    assert torch.allclose(G, jvp_jacobian(lambda zz: res(zz, slice(None)), z), atol=1e-12)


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


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("R", [2, 3, 4, 5])
def test_one_row_projection_is_the_matmuls_value_to_the_bit(R, dtype):
    """``_project`` of one row by products and sequential adds equals the batched matmuls
    ``(Lam v)^T Lam`` it replaces, exactly; more rows (and R > 4) keep the matmuls."""
    from torch_constraints.learn.residuals import project as _project

    g = torch.Generator().manual_seed(R)
    for s in (1, 2):
        Lam = torch.randn(300, 150, s, R, generator=g, dtype=torch.float64).to(dtype)
        v = torch.randn(300, 150, R, generator=g, dtype=torch.float64).to(dtype) * 1e3
        ref = ((Lam @ v[..., None]).transpose(-1, -2) @ Lam).squeeze(-2)
        assert torch.equal(_project(Lam, v), ref)
