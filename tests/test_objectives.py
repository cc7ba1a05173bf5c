"""Tests of the objectives (eqs. 6, 8, 9, 10, 12) and the projector (eq. 3) of
torch_constraints.objectives against hand-computed values."""

import pytest
import torch

from torch_constraints import objectives
from torch_constraints.objectives import (
    eq6,
    eq6_residual,
    eq8,
    eq9,
    eq10,
    eq12,
    null_space_projector,
    row_space_projector,
)

DT = torch.float64


def t(x):
    return torch.tensor(x, dtype=DT)


def _gen(seed):
    return torch.Generator().manual_seed(seed)


def diag(*d):
    return torch.diag(t(list(d)))


# --------------------------------------------------------------------------- Fig. 2/3 example
# A along z, null space = xy-plane, u_ns along y, u_ts along z (R^3).
U_NS = t([[0.0, 2.0, 0.0]])
U_TS = t([[0.0, 0.0, 3.0]])
U = U_NS + U_TS
N_TRUE = diag(1, 1, 0)[None]  # I - z z^T
N_A_X = diag(0, 1, 1)[None]  # A~ = x-axis (Fig. 3a, A~_2): null space = yz-plane
N_A_XZ = diag(0, 1, 0)[None]  # A~ = xz-plane (Fig. 3a, A~_1): null space = y-axis
N_A_YZ = diag(1, 0, 0)[None]  # A~ = yz-plane (Fig. 3b, A~_2): null space = x-axis


def test_fig2_true_projection_is_exact():
    assert float(eq8(U_NS, N_TRUE)) == 0.0
    assert float(eq9(U_TS, N_TRUE)) == 0.0
    assert float(eq10(U_NS, U_TS, N_TRUE)) == 0.0


def test_fig3a_eq8_overestimates_rank():
    # A~ = x-axis: its null space (yz) contains u_ns, so eq. (8) is zero, but it also contains
    # u_ts: eq. (9) = ||u_ts||^2 = 9 catches it.
    assert float(eq8(U_NS, N_A_X)) == 0.0
    assert float(eq9(U_TS, N_A_X)) == pytest.approx(9.0)
    assert float(eq10(U_NS, U_TS, N_A_X)) == pytest.approx(9.0)


def test_fig3b_eq9_underestimates_rank():
    # A~ = yz-plane: null space x-axis, orthogonal to u_ts (eq. 9 = 0) but it kills u_ns:
    # eq. (8) = ||u_ns||^2 = 4.
    assert float(eq9(U_TS, N_A_YZ)) == 0.0
    assert float(eq8(U_NS, N_A_YZ)) == pytest.approx(4.0)
    assert float(eq10(U_NS, U_TS, N_A_YZ)) == pytest.approx(4.0)
    # The identity projection (no constraint) and the zero projection (full rank):
    eye = torch.eye(3, dtype=DT)[None]
    assert float(eq10(U_NS, U_TS, eye)) == pytest.approx(9.0)
    assert float(eq10(U_NS, U_TS, 0 * eye)) == pytest.approx(4.0)
    assert float(eq10(U_NS, U_TS, N_A_XZ)) == 0.0


def test_eq6_by_hand():
    # True u_ns: P u = u_ns exactly.
    assert float(eq6(U_NS, U)) == pytest.approx(0.0, abs=1e-20)
    # u~_ns = (0, 1, 0): P u = (0, 2, 0), minus u~_ns = (0, 1, 0) -> 1.
    assert float(eq6(t([[0.0, 1.0, 0.0]]), U)) == pytest.approx(1.0, rel=1e-12)
    # u~_ns = (1, 2, 0): P u = (4/5)(1, 2, 0); difference -(1/5)(1, 2, 0) -> 5/25 = 0.2.
    assert float(eq6(t([[1.0, 2.0, 0.0]]), U)) == pytest.approx(0.2, rel=1e-12)
    # u~_ns = (1, 1, 0): P u = (1, 1, 0) = u~_ns -> 0 (the direction need not be right).
    assert float(eq6(t([[1.0, 1.0, 0.0]]), U)) == pytest.approx(0.0, abs=1e-20)
    # Summed over points.
    est = t([[0.0, 1.0, 0.0], [1.0, 2.0, 0.0]])
    assert float(eq6(est, U.expand(2, 3))) == pytest.approx(1.2, rel=1e-12)
    # The residual's sign: (u~.u - ||u~||^2) / ||u~||.
    assert eq6_residual(est, U.expand(2, 3)).tolist() == pytest.approx([1.0, -1 / 5**0.5], rel=1e-12)


def test_eq6_matches_projection_definition():
    g = _gen(1)
    Un = torch.randn(4, 6, 3, generator=g, dtype=DT)
    Uu = torch.randn(4, 6, 3, generator=g, dtype=DT)
    want = torch.zeros(4, dtype=DT)
    for b in range(4):
        for n in range(6):
            v = Un[b, n]
            P = torch.outer(v, v) / v.dot(v)
            want[b] += (P @ Uu[b, n] - v).square().sum()
    assert torch.allclose(eq6(Un, Uu), want, rtol=1e-10)
    # Finite at u~_ns = 0 (the residual there is 0).
    assert float(eq6(torch.zeros(1, 3, dtype=DT), U)) == 0.0


def _loop_eq8_eq9(Uns, Uts, Nm):
    e8 = e9 = 0.0
    for n in range(Uns.shape[0]):
        e8 += float((Uns[n] - Nm[n] @ Uns[n]).square().sum())
        e9 += float((Nm[n] @ Uts[n]).square().sum())
    return e8, e9


def test_eq8_eq9_eq10_three_points_by_hand():
    Uns = t([[0.0, 2.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0]])
    Uts = t([[0.0, 0.0, 3.0], [0.0, 0.0, -1.0], [0.0, 0.0, 0.5]])
    Nm = torch.stack([diag(1, 1, 0), diag(0, 1, 1), diag(1, 0, 0)])
    # point 1: exact -> (0, 0); point 2: N u_ns = 0 -> 1, N u_ts = (0,0,-1) -> 1;
    # point 3: u_ns - N u_ns = (0, 1, 0) -> 1, N u_ts = 0 -> 0.
    assert float(eq8(Uns, Nm)) == pytest.approx(2.0)
    assert float(eq9(Uts, Nm)) == pytest.approx(1.0)
    assert float(eq10(Uns, Uts, Nm)) == pytest.approx(3.0)


def test_eq10_is_eq8_plus_eq9_random_batched():
    g = _gen(2)
    Uns = torch.randn(3, 5, 4, generator=g, dtype=DT)
    Uts = torch.randn(3, 5, 4, generator=g, dtype=DT)
    Nm = torch.randn(3, 5, 4, 4, generator=g, dtype=DT)
    assert eq10(Uns, Uts, Nm).shape == (3,)
    assert torch.allclose(eq10(Uns, Uts, Nm), eq8(Uns, Nm) + eq9(Uts, Nm), rtol=1e-12)
    for b in range(3):
        e8, e9 = _loop_eq8_eq9(Uns[b], Uts[b], Nm[b])
        assert float(eq8(Uns, Nm)[b]) == pytest.approx(e8, rel=1e-12)
        assert float(eq9(Uts, Nm)[b]) == pytest.approx(e9, rel=1e-12)


def test_eq10_with_u_ts_from_u_is_distance_to_projected_u():
    """For a projector N and u_ts = u - u_ns, eq. (10) = sum ||u_ns - N u||^2: its minimum over
    u_ns for fixed N is N u (the identity behind experiments/ablations/sinusoidal_span.py)."""
    g = _gen(5)
    A = torch.randn(4, 6, 2, 5, generator=g, dtype=DT)  # (B, N, S, Q), state-dependent
    Nm = null_space_projector(A)
    U = torch.randn(4, 6, 5, generator=g, dtype=DT)
    V = torch.randn(4, 6, 5, generator=g, dtype=DT)
    NU = (Nm @ U[..., None])[..., 0]
    expected = (V - NU).square().sum((-1, -2))
    assert torch.allclose(eq10(V, U - V, Nm), expected, rtol=1e-8)
    assert torch.allclose(eq10(NU, U - NU, Nm), torch.zeros(4, dtype=DT), atol=1e-8)


@pytest.mark.parametrize("S,Q", [(1, 2), (1, 3), (2, 3), (3, 5), (5, 5)])
def test_null_space_projector_properties(S, Q):
    g = _gen(10 * S + Q)
    A = torch.randn(4, 7, S, Q, generator=g, dtype=DT)  # full rank almost surely
    eye = torch.eye(Q, dtype=DT)
    exact = eye - torch.linalg.pinv(A) @ A  # eq. (3) with the Moore-Penrose pseudo-inverse
    assert torch.equal(null_space_projector(A), exact)  # the public eq. (3) is exactly this
    # The learnt models' smooth projector is I - A^T (A A^T + delta I)^-1 A with delta = 1e-10
    # tr(A A^T) (documented): each eigenvalue of A^+ A is shrunk from 1 to s^2 / (s^2 + delta),
    # so the spectral-norm distance to the exact projector is at most delta / s_min^2 per
    # matrix. The tolerances below are that bound (x 1.01) plus round-off, not a guess.
    Nm = eye - row_space_projector(A)
    assert Nm.shape == (4, 7, Q, Q)
    sv = torch.linalg.svdvals(A)
    bound = 1.01 * 1e-10 * sv.square().sum(-1) / sv[..., -1].square() + 1e-12
    assert bool((torch.linalg.matrix_norm(Nm - exact, ord=2) <= bound).all())
    assert torch.allclose(Nm, Nm.transpose(-1, -2), atol=1e-12)
    assert bool((torch.linalg.matrix_norm(Nm @ Nm - Nm, ord=2) <= bound).all())
    ev = torch.linalg.eigvalsh((Nm + Nm.transpose(-1, -2)) / 2)
    assert bool(((ev > 0.5).sum(-1) == Q - S).all())  # rank Q - S
    assert bool(((ev - ev.round()).abs() <= bound[..., None]).all())  # eigenvalues 0 or 1
    trace = Nm.diagonal(dim1=-2, dim2=-1).sum(-1)
    assert bool(((trace - (Q - S)).abs() <= S * bound).all())
    # N A^T = 0: the rows of A are in the kernel of N.
    NA = torch.linalg.matrix_norm(Nm @ A.transpose(-1, -2), ord=2)
    assert bool((NA <= bound * sv[..., 0] + 1e-12).all())


def test_null_space_projector_orthonormal_rows_is_exact():
    g = _gen(7)
    Qm = torch.linalg.qr(torch.randn(5, 4, 4, generator=g, dtype=DT))[0]
    A = Qm[..., :2].transpose(-1, -2)  # (5, 2, 4) orthonormal rows
    want = torch.eye(4, dtype=DT) - A.transpose(-1, -2) @ A
    assert torch.allclose(null_space_projector(A), want, atol=1e-9)


def test_null_space_projector_of_empty_constraint():
    Nm = null_space_projector(torch.zeros(2, 0, 3, dtype=DT))
    assert torch.equal(Nm, torch.eye(3, dtype=DT).expand(2, 3, 3))


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_null_space_projector_of_zero_constraint(dtype):
    # A zero constraint row (a singular A): A^+ A = 0, so N = I (eq. 3 with pinv).
    Nz = null_space_projector(torch.zeros(2, 1, 3, dtype=dtype))
    assert torch.allclose(Nz, torch.eye(3, dtype=dtype).expand(2, 3, 3))


def test_null_space_projector_rank_deficient_matches_pinv():
    # Two parallel rows: rank 1, the projector is I - a a^T / ||a||^2.
    a = t([1.0, 2.0, 2.0])
    A = torch.stack([a, -2 * a])[None]
    Nm = null_space_projector(A)[0]
    want = torch.eye(3, dtype=DT) - torch.outer(a, a) / 9
    assert torch.allclose(Nm, want, atol=1e-8)


def test_eq12_equals_eq8_with_candidate_rows():
    g = _gen(3)
    Nn, S, R, Q = 6, 2, 3, 4
    Lam = torch.randn(2, Nn, S, R, generator=g, dtype=DT)
    Phi = torch.randn(2, Nn, R, Q, generator=g, dtype=DT)
    Uns = torch.randn(2, Nn, Q, generator=g, dtype=DT)
    A = Lam @ Phi
    Nm = torch.eye(Q, dtype=DT) - torch.linalg.pinv(A) @ A
    assert eq12(Uns, Lam, Phi).shape == (2,)
    assert torch.allclose(eq12(Uns, Lam, Phi), eq8(Uns, Nm), rtol=1e-8)
    # and, by hand, sum_n u^T (A^+ A) u
    want = sum(float(Uns[0, n] @ torch.linalg.pinv(A[0, n]) @ A[0, n] @ Uns[0, n]) for n in range(Nn))
    assert float(eq12(Uns, Lam, Phi)[0]) == pytest.approx(want, rel=1e-8)


def test_eq12_fig2_selection():
    # Phi = I (candidates x, y, z), Lam selects z: eq. (12) = ||u_ns . z||^2 = 0; selecting y
    # gives ||u_ns||^2 = 4.
    Phi = torch.eye(3, dtype=DT)[None]
    assert float(eq12(U_NS, t([[[0.0, 0.0, 1.0]]]), Phi)) == pytest.approx(0.0, abs=1e-12)
    assert float(eq12(U_NS, t([[[0.0, 1.0, 0.0]]]), Phi)) == pytest.approx(4.0, rel=1e-8)


def test_public_objectives_module():
    assert objectives.eq10 is eq10
    assert set(objectives.__all__) >= {"eq6", "eq8", "eq9", "eq10", "eq12", "null_space_projector"}
