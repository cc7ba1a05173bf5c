"""Null-space policy learning (torch_constraints.policy): the RBF and MLP policies, their NCPE
on the toy system, files and indexing, and a bounded policy where the projection vanishes."""

from __future__ import annotations

import pytest
import torch

import torch_constraints as tc
from torch_constraints.policy import fit_policy
from torch_constraints.systems import toy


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


def test_policy_stays_bounded_where_the_learnt_projection_vanishes():
    """A full-rank learnt A~ (N~ ~ 1e-10, as the regularised pseudo-inverse gives) leaves pi~
    unidentified: the ridge must give a small pi~, not huge weights (a relative-to-H ridge gave
    NCPE 1e30 on such a sinusoidal trial)."""
    tr = toy.generate("sinusoidal", 150, seed=0)[0]
    Nproj = torch.full((1, 150, 2, 2), 0.0, dtype=torch.float64) + 1e-10 * torch.eye(2, dtype=torch.float64)
    pol = fit_policy(tr.X[None], tr.u_ns[None], Nproj, "rbf", basis=16)
    with torch.no_grad():
        assert float(pol(tr.X[None]).abs().max()) <= 10 * float(tr.u_ns.abs().max())
