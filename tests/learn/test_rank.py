"""Rows and rank (torch_constraints.learn.rank): rows added while eq. (10) falls (§III-C),
``max_rank``, degenerate ranks, the closed form of constant rows (Alg. 2, ``constraint_basis=1``),
the polish of the kept rows on all points, and the planar arm near and at its singularity
(where the first row is retried by eq. 10)."""

from __future__ import annotations

import math

import pytest
import torch
from helpers import assert_finite_projector, assert_projector, const_3d, time_limit

import torch_constraints as tc
from torch_constraints.metrics import nppe
from torch_constraints.objectives import eq10
from torch_constraints.systems import toy
from torch_constraints.systems.planar_arm import PlanarArm

DT = torch.float64


def _gen(seed):
    return torch.Generator().manual_seed(seed)


# --------------------------------------------------------------------------- max_rank, degenerate ranks
def test_max_rank_caps_rows(rank2_data):
    A, (X, U, _, _), (Xt, _, _, _) = rank2_data
    model = tc.learn_constraints(X[:150], U[:150], ns_basis=27, constraint_basis=1, max_rank=1)
    assert model.rank == 1
    assert model.eq10.shape == (2,)
    At = model.constraint(Xt)
    assert At.shape == (300, 1, 3)
    # The one row kept lies in the true row space (a direction of the task space).
    assert float((At - At @ A.T @ A).abs().max()) < 1e-4
    assert_projector(model.projection(Xt), 2)


def test_max_rank_zero_gives_identity():
    d = toy.generate("linear", 100, seed=4)[0]
    model = tc.learn_constraints(d.X, d.U, max_rank=0)
    assert model.rank == 0
    assert model.constraint(d.X).shape == (100, 0, 2)
    assert torch.equal(model.projection(d.X), torch.eye(2, dtype=DT).expand(100, 2, 2))


def test_no_task_part_gives_rank_zero():
    d = toy.generate("linear", 150, seed=5)[0]
    U = toy.toy_policy("linear", d.X)  # u = pi: no task-space part
    model = tc.learn_constraints(d.X, U)
    assert model.rank == 0
    assert torch.equal(model.projection(d.X), torch.eye(2, dtype=DT).expand(150, 2, 2))


def test_no_task_part_gives_rank_zero_seed1():
    d = toy.generate("linear", 150, seed=1)[0]
    model = tc.learn_constraints(d.X, toy.toy_policy("linear", d.X))
    assert model.rank == 0


def test_no_null_space_part_gives_full_rank():
    d = toy.generate("linear", 150, seed=6)[0]
    U = torch.randn(150, 2, generator=_gen(6), dtype=DT)  # A = I: u = b, random per point
    model = tc.learn_constraints(d.X, U)
    assert model.rank == 2
    assert float(model.projection(d.X).abs().max()) < 1e-6


def test_no_null_space_part_gives_full_rank_3d():
    A = torch.eye(3, dtype=DT)
    X, U, _, _ = const_3d(120, 7, A, null=False)
    model = tc.learn_constraints(X, U, ns_basis=10, constraint_basis=1)
    assert model.rank == 3
    assert float(model.projection(X).abs().max()) < 1e-6


def test_objective_eq8(toy_linear):
    train, test, _ = toy_linear
    model = tc.learn_constraints(train.X, train.U, objective="eq8")
    assert model.rank == 1
    assert float(nppe(test.N, model.projection(test.X), test.pi, test.U)) < 1e-6


# --------------------------------------------------------------------------- closed form (constant rows)
def test_closed_form_constant_rows_are_eq10_optimal():
    """constraint_basis=1 (Alg. 2): the closed form reaches the eq. (10) of the LM search over
    constant rows (or lower), with the same ranks, orthonormal rows, and reports eq. (10) as
    recomputed from its projection."""
    tr = toy.generate("sinusoidal", 150, trials=6, seed=5)
    ns = tc.learn_constraints(tr.X, tr.U, max_rank=0)
    U_ns = ns.null_space_component(tr.X)
    fast = tc.learn_constraints(tr.X, tr.U, null_space_component=U_ns, state_dependent=False)
    slow = tc.learn_constraints(tr.X, tr.U, null_space_component=U_ns, row_model="constant")
    assert torch.equal(fast.ranks, slow.ranks)
    for b in range(6):
        r = int(fast.ranks[b])
        assert float(fast.eq10[b, r]) <= float(slow.eq10[b, r]) * (1 + 1e-6) + 1e-12
    A = fast.constraint(tr.X)  # (B, N, S_max, Q), constant rows
    G = A @ A.transpose(-1, -2)
    eye = torch.diag_embed((torch.arange(A.shape[2]) < fast.ranks[:, None]).double())[:, None]
    torch.testing.assert_close(G, eye.expand_as(G), atol=1e-12, rtol=0)
    torch.testing.assert_close(A, A[:, :1].expand_as(A))
    scale = tr.U.square().sum(-1).mean(-1).sqrt()[:, None, None]
    E = eq10(U_ns / scale, (tr.U - U_ns) / scale, fast.projection(tr.X))
    want = fast.eq10.gather(1, fast.ranks[:, None])[:, 0]
    torch.testing.assert_close(E, want, rtol=1e-9, atol=1e-12)


def test_closed_form_recovers_a_known_constant_constraint():
    """Exact u_ns of a rank-2 constant constraint in R^4: the learnt row space is the true one."""
    g = torch.Generator().manual_seed(1)
    N, Q = 200, 4
    A = torch.linalg.qr(torch.randn(Q, 2, generator=g, dtype=torch.float64))[0].T  # (2, Q)
    Nt = torch.eye(Q, dtype=torch.float64) - A.T @ A
    X = torch.rand(N, 3, generator=g, dtype=torch.float64)
    pi = torch.randn(N, Q, generator=g, dtype=torch.float64)
    b = torch.randn(N, 2, generator=g, dtype=torch.float64)
    U_ns, U_ts = pi @ Nt, b @ A
    m = tc.learn_constraints(X, U_ns + U_ts, null_space_component=U_ns, state_dependent=False)
    assert m.rank == 2
    torch.testing.assert_close(m.projection(X)[0], Nt, atol=1e-10, rtol=0)
    assert not math.isnan(float(m.eq10[2]))


# --------------------------------------------------------------------------- polish on all points
def test_reported_eq10_is_that_of_all_points():
    """After the polish on all points, ``model.eq10`` at the kept rank is eq. (10) of the final
    model on every training point (normalised units), not the subsample's."""
    train = toy.generate("limit_cycle", 800, seed=2)[0]
    model = tc.learn_constraints(train.X, train.U, select_points=200)
    scale = train.U.square().sum(-1).mean().sqrt()
    Uns = model.null_space_component(train.X) / scale
    E = eq10(Uns, train.U / scale - Uns, model.projection(train.X))
    assert float(model.eq10[model.rank]) == pytest.approx(float(E), rel=1e-6, abs=1e-12)


def test_state_dependent_rows_polished_on_all_points():
    """A state-dependent constraint (RBF rows) learnt with selection on 300 of 1 200 points is
    as accurate as with selection on all of them (absolute NPPE, as in Table I's check). The
    subsample must be large against the basis: with 150 points (120 to fit 72 weights of
    36 RBFs) step 1 picks another width and NPPE is 30x worse."""
    train = toy.generate("linear", 1200, seed=21, constraint="state_dependent")[0]
    test = toy.generate("linear", 500, seed=22, constraint="state_dependent")[0]
    errs = {}
    for sp in (None, 300):
        m = tc.learn_constraints(train.X, train.U, ns_basis=36, select_points=sp)
        assert m.rank == 1
        errs[sp] = float(tc.nppe(test.N, m.projection(test.X), test.pi, test.U))
    assert errs[300] <= max(3 * errs[None], 1e-6)


# --------------------------------------------------------------------------- planar arm: singularity
def _arm_data(n, seed, q0, spread, task="joint_speed", arm=None):
    """i.i.d. states ``q = q0 + U(-spread, spread)^3`` of the planar arm, selection (x, z), and
    ``u = A^+ b + N pi`` (``pi = -q``). ``task="joint_speed"``: ``b = A v`` with a random joint
    velocity ``v`` (|v| ~ 0.5, so ``u_ts = A^+ A v`` stays bounded near the singularity);
    ``"task_space"``: ``b ~ N(0, 0.1^2)`` in task space (``u_ts = A^+ b`` grows like
    ``1/sigma_min(A)``)."""
    arm = arm or PlanarArm()
    g = torch.Generator().manual_seed(seed)
    q = torch.tensor(q0, dtype=torch.float64) + spread * (
        2 * torch.rand(n, 3, generator=g, dtype=torch.float64) - 1
    )
    A = arm.constraint(q, "xz")
    Ap = torch.linalg.pinv(A)
    Nm = torch.eye(3, dtype=q.dtype) - Ap @ A
    if task == "joint_speed":
        b = (A @ (0.3 * torch.randn(n, 3, 1, generator=g, dtype=q.dtype)))[..., 0]
    else:
        b = 0.1 * torch.randn(n, 2, generator=g, dtype=q.dtype)
    pi = -q
    u_ts = (Ap @ b[..., None])[..., 0]
    u_ns = (Nm @ pi[..., None])[..., 0]
    return dict(X=q, U=u_ts + u_ns, N=Nm, pi=pi, u_ns=u_ns, u_ts=u_ts, A=A)


def _projection_error(Nm, N_true):
    """Mean squared Frobenius distance of the projections (scale-free; 1 for a wrong 1-D null
    space, 0 for the right one)."""
    return float((Nm - N_true).square().sum((-1, -2)).mean())


@pytest.fixture(scope="module")
def arm():
    return PlanarArm()


@pytest.mark.parametrize("algorithm", [1, 2])
def test_arm_near_singularity(arm, algorithm):
    """The arm close to stretched out: q2, q3 in [0.002, 0.022] rad, cond(A) 170 to 990,
    bounded joint speeds. Both algorithms find rank 2 and the null space: mean
    ||N - N~||_F^2 below 1e-2 (measured 2.6e-4 Alg. 1, 6.3e-4 Alg. 2, against 1e-13 / 3e-12
    for the same spread far from the singularity, q = (0.3, 1.5, 0.5))."""
    tr = _arm_data(150, 1, (0.3, 0.012, 0.012), 0.01, arm=arm)
    te = _arm_data(150, 2, (0.3, 0.012, 0.012), 0.01, arm=arm)
    sv = torch.linalg.svdvals(tr["A"])
    assert float((sv[:, 0] / sv[:, 1]).max()) > 500  # near-singular indeed
    kw = dict(centres="kmeans")
    if algorithm == 1:
        kw["features"] = lambda X: arm.task(X)[1]  # candidate rows: the task Jacobian (x, z, psi)
    with time_limit(120, "learn_constraints"):
        m = tc.learn_constraints(tr["X"], tr["U"], **kw)
    Nm = m.projection(te["X"])
    # Alg. 1's projection uses a shifted pseudo-inverse (shift 1e-10 tr(A A^T), objectives.
    # row_space_projector): its eigenvalues are off by ~1e-10 cond(A~)^2, measured 1.2e-5 here.
    assert_finite_projector(Nm, 1e-4 if algorithm == 1 else 1e-8)
    assert m.rank == 2
    assert _projection_error(Nm, te["N"]) < 1e-2
    assert bool(torch.isfinite(m.null_space_component(te["X"])).all())


def test_arm_at_singularity(arm):
    """The arm exactly stretched out (q2 = q3 = 0): A = (J_x; J_z) has rank 1. The data do not
    tell rank 1 from 2 (u_ns = N pi spans one direction of the 2-D null space at each point),
    so either rank is right if it explains the data: NPPE and NPOE below 1e-3 (measured
    7.8e-5 Alg. 2, 2e-7 Alg. 1)."""

    def data(seed):
        d = _arm_data(120, seed, (0.3, 0.0, 0.0), 0.0, arm=arm)
        g = torch.Generator().manual_seed(seed + 10)
        q = torch.zeros(120, 3, dtype=torch.float64)
        q[:, 0] = 0.6 * torch.rand(120, generator=g, dtype=torch.float64)
        A = arm.constraint(q, "xz")
        assert int(torch.linalg.matrix_rank(A).max()) == 1
        Ap = torch.linalg.pinv(A)
        Nm = torch.eye(3, dtype=q.dtype) - Ap @ A
        b = 0.1 * torch.randn(120, 2, generator=g, dtype=q.dtype)
        d.update(X=q, A=A, N=Nm, pi=-q, u_ts=(Ap @ b[..., None])[..., 0], u_ns=(Nm @ -q[..., None])[..., 0])
        d["U"] = d["u_ts"] + d["u_ns"]
        return d

    tr, te = data(1), data(2)
    for kw in ({}, {"features": lambda X: arm.task(X)[1]}):
        m = tc.learn_constraints(tr["X"], tr["U"], centres="kmeans", **kw)
        Nm = m.projection(te["X"])
        assert_finite_projector(Nm, 1e-6)
        assert m.rank in (1, 2)
        assert float(nppe(te["N"], Nm, te["pi"], te["U"])) < 1e-3
        assert float(tc.npoe(Nm, te["u_ns"], te["u_ts"], te["U"])) < 1e-3


def _near_singular_task_space(arm, algorithm):
    tr = _arm_data(150, 1, (0.3, 0.05, 0.05), 0.05, task="task_space", arm=arm)
    te = _arm_data(150, 2, (0.3, 0.05, 0.05), 0.05, task="task_space", arm=arm)
    kw = dict(centres="kmeans", null_space_component=tr["u_ns"])
    if algorithm == 1:
        kw["features"] = lambda X: arm.task(X)[1]
    m = tc.learn_constraints(tr["X"], tr["U"], **kw)
    return m, _projection_error(m.projection(te["X"]), te["N"])


def test_arm_near_singularity_task_space_b(arm):
    """Near-singular arm with task-space b (|u_ts| up to ~25, u_ns only ~0.1 % of the energy)
    and the true u_ns given, Alg. 1: rank 2 and the null space. The eq. (8) row of rank 1 is
    any direction of the row space and missed u_ts (eq. 10: 149.9 -> 149.9, rank 0) until a
    rejected row is retried by eq. (10) itself (Trainer._retry_first_row: 149.9 -> 0.033)."""
    m, err = _near_singular_task_space(arm, 1)
    assert m.rank == 2
    assert err < 0.1


# --------------------------------------------------------------------------- known failures
# strict: a fix makes the test pass, and then the xfail mark must go.


@pytest.mark.xfail(
    strict=True,
    reason="Alg. 2, same data: the row space turns fast near the singularity. Constant rows "
    "(chosen): the retried first row 149.9 -> 7.0, the eq. (8) second row misses u_ts again "
    "(7.0 -> 7.01), rank 1; RBF rows 0.30 -> 0.27, above the 0.085 of the full-rank constraint "
    "(N = 0, eq. 10 = sum ||u_ns||^2), rank 3",
)
def test_arm_near_singularity_task_space_b_alg2_known(arm):
    m, err = _near_singular_task_space(arm, 2)
    assert m.rank == 2
    assert err < 0.1
