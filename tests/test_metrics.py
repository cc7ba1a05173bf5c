"""Tests of the error measures (torch_constraints.metrics): NPPE, NPOE, NNCE (eqs. 14-16) and
NUPE, NCPE against hand-computed values."""

import pytest
import torch

import torch_constraints as tc
from torch_constraints import metrics, nnce, npoe, nppe
from torch_constraints.objectives import eq10, null_space_projector

DT = torch.float64


def t(x):
    return torch.tensor(x, dtype=DT)


def _gen(seed):
    return torch.Generator().manual_seed(seed)


def diag(*d):
    return torch.diag(t(list(d)))


# Two points in R^2: U = [[1, 0], [3, 2]], mean (2, 1), deviations (-1,-1), (1,1):
# sigma_u^2 = mean ||u - mean||^2 = 2 (the total, population variance: per-dimension
# population variances 1 + 1; the sample variance would give 4, one dimension alone 1).
M_UNS = t([[1.0, 0.0], [3.0, 0.0]])
M_UTS = t([[0.0, 0.0], [0.0, 2.0]])
M_U = M_UNS + M_UTS
M_NTRUE = diag(1, 0).expand(2, 2, 2)


def test_total_variance_definition():
    assert float(metrics.total_variance(M_U)) == pytest.approx(2.0)
    g = _gen(4)
    Ur = torch.randn(3, 50, 4, generator=g, dtype=DT)
    want = torch.stack([((Ur[b] - Ur[b].mean(0)) ** 2).sum(-1).mean() for b in range(3)])
    assert torch.allclose(metrics.total_variance(Ur), want)
    assert torch.allclose(metrics.total_variance(Ur), Ur.var(dim=1, unbiased=False).sum(-1))
    # Shift-invariant, scales quadratically.
    assert torch.allclose(metrics.total_variance(3 * Ur + 7), 9 * metrics.total_variance(Ur))


def test_nppe_by_hand():
    pi = t([[1.0, 1.0], [2.0, 0.0]])
    # N~ = I: N pi = (1, 0), (2, 0); N~ pi = (1, 1), (2, 0); errors 1 and 0 -> (1/2)(1)/2.
    assert float(nppe(M_NTRUE, torch.eye(2, dtype=DT).expand(2, 2, 2), pi, M_U)) == pytest.approx(0.25)
    # N~ = 0: errors ||N pi||^2 = 1, 4 -> (5/2)/2.
    assert float(nppe(M_NTRUE, torch.zeros(2, 2, 2, dtype=DT), pi, M_U)) == pytest.approx(1.25)
    assert float(nppe(M_NTRUE, M_NTRUE, pi, M_U)) == 0.0


def test_npoe_by_hand():
    eye = torch.eye(2, dtype=DT).expand(2, 2, 2)
    # N~ = I: u_ns term 0; ||u_ts||^2 = 0, 4 -> (4/2)/2 = 1.
    assert float(npoe(eye, M_UNS, M_UTS, M_U)) == pytest.approx(1.0)
    # N~ = 0: ||u_ns||^2 = 1, 9 -> (10/2)/2 = 2.5.
    assert float(npoe(0 * eye, M_UNS, M_UTS, M_U)) == pytest.approx(2.5)
    # N~ = the true projection: 0.
    assert float(npoe(M_NTRUE, M_UNS, M_UTS, M_U)) == 0.0
    # NPOE equals eq. (10) / (N sigma^2).
    for Nl in (eye, 0 * eye, diag(0.5, 0.5).expand(2, 2, 2)):
        want = float(eq10(M_UNS, M_UTS, Nl)) / (2 * 2.0)
        assert float(npoe(Nl, M_UNS, M_UTS, M_U)) == pytest.approx(want)


def test_nnce_by_hand():
    est = t([[1.0, 1.0], [3.0, 0.0]])
    assert float(nnce(M_UNS, est, M_U)) == pytest.approx(0.25)
    assert float(nnce(M_UNS, t([[0.0, 0.0], [0.0, 0.0]]), M_U)) == pytest.approx(2.5)
    assert float(nnce(M_UNS, M_UNS, M_U)) == 0.0


def test_metrics_zero_for_exact_components_random():
    g = _gen(5)
    B, Nn, Q, S = 2, 40, 3, 1
    A = torch.randn(B, Nn, S, Q, generator=g, dtype=DT)
    Nm = null_space_projector(A)
    pi = torch.randn(B, Nn, Q, generator=g, dtype=DT)
    b = torch.randn(B, Nn, S, generator=g, dtype=DT)
    Uts = torch.einsum("bnqs,bns->bnq", torch.linalg.pinv(A), b)
    Uns = torch.einsum("bnij,bnj->bni", Nm, pi)
    Uu = Uts + Uns
    assert nppe(Nm, Nm, pi, Uu).shape == (B,)
    assert float(nppe(Nm, Nm, pi, Uu).abs().max()) == 0.0
    assert float(npoe(Nm, Uns, Uts, Uu).abs().max()) < 1e-20
    assert float(nnce(Uns, Uns, Uu).abs().max()) == 0.0
    # And a wrong projection is penalised.
    assert bool((nppe(Nm, torch.eye(Q, dtype=DT).expand_as(Nm), pi, Uu) > 1e-3).all())
    assert bool((npoe(torch.eye(Q, dtype=DT).expand_as(Nm), Uns, Uts, Uu) > 1e-3).all())


def test_nupe_ncpe_hand_computed():
    pi = torch.tensor([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]], dtype=torch.float64)
    pl = torch.tensor([[1.0, 1.0], [0.0, 1.0], [0.0, 1.0]], dtype=torch.float64)
    N = torch.tensor([[1.0, 0.0], [0.0, 0.0]], dtype=torch.float64).expand(3, 2, 2)
    # sigma_pi^2: mean (2/3, 2/3), squared deviations 5/9, 5/9, 2/9 -> 4/9
    assert float(tc.nupe(pi, pl)) == pytest.approx((1 + 0 + 1) / 3 / (4 / 9))  # 1.5
    assert float(tc.ncpe(N, pi, pl)) == pytest.approx((0 + 0 + 1) / 3 / (4 / 9))  # 0.75
