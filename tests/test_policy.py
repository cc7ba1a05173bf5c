"""Null-space policy learning (torch_constraints.policy), NUPE/NCPE, and the closed-form
state-independent constraint of Alg. 2 (constraint_basis=1)."""

from __future__ import annotations

import math

import pytest
import torch

import torch_constraints as tc
from torch_constraints.objectives import eq10
from torch_constraints.policy import fit_policy
from torch_constraints.systems import toy
from torch_constraints.trainer import Trainer


@pytest.fixture(scope="module")
def toy_models():
    out = {}
    for pol in ("limit_cycle", "linear"):
        tr = toy.generate(pol, 150, trials=5, seed=0)
        te = toy.generate(pol, 150, trials=5, seed=1, theta=tr.theta)
        out[pol] = (tc.learn_constraints(tr.X, tr.U, policy="rbf"), tr, te)
    return out


@pytest.mark.parametrize("pol", ["limit_cycle", "linear"])
def test_learnt_policy_ncpe_on_toy(toy_models, pol):
    """Issue acceptance: learnt from data alone (step 1, rows, rank, then pi~), NCPE <= 1e-2 on
    test data for the limit-cycle and linear policies."""
    model, _, te = toy_models[pol]
    e = tc.evaluate(model, te.X, te.U, N=te.N, pi=te.pi)
    assert bool((e["NCPE"] <= 1e-2).all()), e["NCPE"]
    # NUPE includes the part of pi along the constraint, which no data reveal: not small
    assert bool((e["NUPE"] > e["NCPE"]).all())


def test_rbf_policy_is_the_least_squares_solution():
    """The chunked normal equations give the explicit least-squares solution of
    ||u_ns - N W^T beta||^2 (a tiny ridge only)."""
    g = torch.Generator().manual_seed(0)
    B, N, P, Q = 2, 60, 2, 3
    X = torch.rand(B, N, P, generator=g, dtype=torch.float64)
    A = torch.randn(B, N, 1, Q, generator=g, dtype=torch.float64)
    Nproj = torch.eye(Q, dtype=torch.float64) - A.transpose(-1, -2) @ A / (A * A).sum((-1, -2), keepdim=True)
    U_ns = torch.randn(B, N, Q, generator=g, dtype=torch.float64)
    pol = fit_policy(X, U_ns, Nproj, "rbf", basis=4, ridge=1e-12)
    beta = pol.basis(X)  # (B, N, M)
    for b in range(B):
        J = torch.einsum("niq,nm->nimq", Nproj[b], beta[b]).reshape(N * Q, -1)
        w = torch.linalg.lstsq(J, U_ns[b].reshape(-1, 1)).solution
        torch.testing.assert_close(pol.weight[b].detach().reshape(-1), w[:, 0], atol=1e-6, rtol=1e-6)


def test_mlp_policy_and_exact_targets():
    """Given the true u_ns (a model fitted with it), both policy models fit pi through N."""
    tr = toy.generate("limit_cycle", 150, seed=3)[0]
    te = toy.generate("limit_cycle", 150, seed=4, theta=tr.theta)[0]
    model = tc.learn_constraints(tr.X, tr.U, null_space_component=tr.u_ns, state_dependent=False)
    for kind in ("rbf", "mlp"):
        model.fit_policy(tr.X, tr.u_ns, policy=kind)
        ncpe = float(tc.ncpe(te.N, te.pi, model.policy(te.X)))
        assert ncpe <= 1e-2, (kind, ncpe)


def test_policy_survives_save_load_and_indexing(tmp_path, toy_models):
    model, _, te = toy_models["limit_cycle"]
    path = tmp_path / "m.pt"
    model.save(path)
    same = tc.load(path)
    torch.testing.assert_close(same.policy(te.X), model.policy(te.X), rtol=0, atol=0)
    torch.testing.assert_close(model[2].policy(te.X[2]), model.policy(te.X)[2], rtol=0, atol=0)
    plain = tc.learn_constraints(te.X[0], te.U[0], max_rank=1)
    with pytest.raises(RuntimeError, match="no policy"):
        plain.policy(te.X[0])
    with pytest.raises(ValueError, match="policy"):
        tc.learn_constraints(te.X[0], te.U[0], policy="gp")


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


def test_state_dependent_flag_is_checked():
    d = toy.generate("linear", 50, seed=0)[0]
    with pytest.raises(TypeError, match="state_dependent"):
        tc.learn_constraints(d.X, d.U, state_dependent="no")
    assert Trainer(constraint_basis=1).constraint_basis == 1


def test_policy_stays_bounded_where_the_learnt_projection_vanishes():
    """A full-rank learnt A~ (N~ ~ 1e-10, as the regularised pseudo-inverse gives) leaves pi~
    unidentified: the ridge must give a small pi~, not huge weights (a relative-to-H ridge gave
    NCPE 1e30 on such a sinusoidal trial)."""
    tr = toy.generate("sinusoidal", 150, seed=0)[0]
    Nproj = torch.full((1, 150, 2, 2), 0.0, dtype=torch.float64) + 1e-10 * torch.eye(2, dtype=torch.float64)
    pol = fit_policy(tr.X[None], tr.u_ns[None], Nproj, "rbf", basis=16)
    with torch.no_grad():
        assert float(pol(tr.X[None]).abs().max()) <= 10 * float(tr.u_ns.abs().max())
