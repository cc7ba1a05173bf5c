"""Large-N path: model selection on a subsample, final fits on every point (Trainer.select_points)."""

from __future__ import annotations

import pytest
import torch

import torch_constraints as tc
from torch_constraints.learn.splits import selection_points
from torch_constraints.objectives import eq10
from torch_constraints.systems import toy


def test_selection_subsample_takes_whole_groups():
    groups = torch.arange(1000) // 50  # 20 trajectories of 50
    idx = selection_points(1000, 120, 3, groups, "cpu")
    chosen = torch.unique(groups[idx])
    assert len(chosen) == 3  # 2 groups hold 100 < 120 points: a third is needed
    assert torch.equal(idx, torch.nonzero(torch.isin(groups, chosen)).squeeze(1))  # whole groups
    assert torch.equal(idx, selection_points(1000, 120, 3, groups, "cpu"))  # seeded
    assert selection_points(100, 120, 3, None, "cpu") is None  # small N: all
    plain = selection_points(1000, 120, 3, None, "cpu")
    assert len(plain) == 120 and len(torch.unique(plain)) == 120


@pytest.mark.parametrize("policy", ["limit_cycle", "linear"])
def test_subsampled_selection_matches_full_selection(policy):
    train = toy.generate(policy, 800, seed=0)[0]
    test = toy.generate(policy, 300, seed=1, theta=train.theta)[0]
    full = tc.learn_constraints(train.X, train.U, select_points=None)
    sub = tc.learn_constraints(train.X, train.U, select_points=200)
    assert sub.rank == full.rank == 1
    e_full = float(tc.nppe(test.N, full.projection(test.X), test.pi, test.U))
    e_sub = float(tc.nppe(test.N, sub.projection(test.X), test.pi, test.U))
    assert e_sub <= max(3 * e_full, 1e-6)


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
