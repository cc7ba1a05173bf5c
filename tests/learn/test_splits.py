"""Validation splits and the model-selection subsample (torch_constraints.learn.splits): the
large-N path selects models on a subsample of whole groups and fits on every point."""

import pytest
import torch

import torch_constraints as tc
from torch_constraints.learn.splits import selection_points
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
