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


def _constant(per: str, n: int = 600):
    from torch_constraints.systems import synthetic

    return synthetic.constant_constraint(3, 1, n, system_seed=0, seed=0, policy="linear", per=per)


def test_trajectory_order_is_told_from_independent_points():
    from torch_constraints.learn.splits import ordered_like_trajectories

    traj, point = _constant("trajectory"), _constant("point")
    X, U = torch.stack([traj.X, point.X]), torch.stack([traj.U, point.U])
    assert ordered_like_trajectories(X, U).tolist() == [True, False]
    perm = torch.randperm(len(traj.X), generator=torch.Generator().manual_seed(0))
    assert not bool(ordered_like_trajectories(traj.X[perm][None], traj.U[perm][None]))  # shuffled
    assert not bool(ordered_like_trajectories(traj.X[None, :10], traj.U[None, :10]))  # too few to judge
    # states on an ordered grid with independent actions: not trajectories
    a = torch.linspace(-1, 1, 20, dtype=torch.float64)
    grid = torch.cartesian_prod(a, a)[None]
    assert not bool(ordered_like_trajectories(grid, torch.randn(1, 400, 2, dtype=torch.float64)))


def test_trajectories_without_groups_are_flagged_and_with_groups_not():
    """Held-out single points of trajectories have training neighbours in time: the rank is
    flagged with a message that asks for groups=; with the trajectories as groups no such flag."""
    import warnings

    traj = _constant("trajectory", 200)
    with pytest.warns(tc.AmbiguousRankWarning, match="trajectory order"):
        m = tc.learn_constraints(traj.X, traj.U)
    assert bool(m.train_info.ambiguous)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        tc.learn_constraints(traj.X, traj.U, groups=traj.traj)
    assert not [w for w in caught if "trajectory order" in str(w.message)]
