"""Model selection of the rows (torch_constraints.learn.selection): ``row_ridge="auto"`` per
problem by held-out eq. (10), and its batched ridges against one grow per ridge."""

import torch
from helpers import SD_SEEDS

import torch_constraints as tc
from torch_constraints.learn import selection as selection_module
from torch_constraints.metrics import nppe
from torch_constraints.systems import toy
from torch_constraints.systems.planar_arm import PlanarArm


def test_row_ridge_auto_keeps_a_turning_row(state_dependent):
    """A fixed ridge stops the state-dependent row from turning (wrong rank); "auto" sees it
    on held-out eq. (10) and picks no ridge, with the results of no ridge."""
    train, test = state_dependent
    fixed = tc.learn_constraints(train.X, train.U, ns_basis=36, row_ridge=1e-4, method="paper")
    assert (fixed.ranks != 1).any()
    auto = tc.learn_constraints(train.X, train.U, ns_basis=36, row_ridge="auto", method="paper")
    assert auto.ranks.tolist() == [1] * SD_SEEDS
    assert auto.train_info.row_ridge.tolist() == [0.0] * SD_SEEDS
    assert float(nppe(test.N, auto.projection(test.X), test.pi, test.U).median()) <= 1e-4


def test_row_ridge_auto_per_problem_equals_fixed_ridges():
    """Problems of one batch get their own ridge; each equals the fit with that ridge fixed."""
    tr = toy.generate("sinusoidal", 150, trials=6, seed=4)
    auto = tc.learn_constraints(tr.X, tr.U, row_model="rbf", row_ridge="auto", method="paper")
    ridges = auto.train_info.row_ridge
    assert set(ridges.tolist()) == {0.0, 1e-4}  # measured: 3 of these 6 get the ridge
    for b in range(6):
        one = tc.learn_constraints(
            tr.X[b], tr.U[b], row_model="rbf", row_ridge=float(ridges[b]), method="paper"
        )
        torch.testing.assert_close(auto[b].projection(tr.X[b]), one.projection(tr.X[b]), atol=1e-6, rtol=0)


def test_row_ridge_auto_batched_ridges_equal_one_grow_per_ridge(monkeypatch):
    """The ridges' grows batched as copies of the problems give what one grow per ridge gives:
    the same ridges, ranks and rows, to the bit (both state-dependent row models of Q = 3)."""
    arm = PlanarArm()
    d = arm.generate("xz", n_traj=6, n_steps=20, seed=2)
    X, U = d.X.reshape(2, -1, 3), d.U.reshape(2, -1, 3)
    kw = dict(centres="kmeans", ns_basis=16, row_model="auto", row_ridge="auto", method="paper")
    batched = tc.learn_constraints(X, U, **kw)
    monkeypatch.setattr(selection_module, "one_chunk", lambda *a: False)
    apart = tc.learn_constraints(X, U, **kw)
    assert torch.equal(batched.train_info.row_ridge, apart.train_info.row_ridge)
    assert torch.equal(batched.ranks, apart.ranks)
    assert torch.equal(batched.projection(X), apart.projection(X))
