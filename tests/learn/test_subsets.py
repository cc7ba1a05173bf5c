"""Algorithm 1 under the joint method (torch_constraints.learn.subsets): the rank read off the
candidate-row subsets whose ``N_T u`` is predictable held out, no step-1 estimate."""

from __future__ import annotations

import warnings

import pytest
import torch

import torch_constraints as tc
from torch_constraints.learn.subsets import SubsetRows, n_subsets, read_shares
from torch_constraints.systems.planar_arm import PlanarArm

DT = torch.float64


@pytest.fixture(scope="module")
def arm():
    return PlanarArm()


@pytest.mark.parametrize(
    "shares, R, rank, clear",
    [
        ([0.02, 1e-14, 1e-15, 0.0], 3, 1, True),  # task x: the task row removes all but rounding
        ([0.17, 0.06, 3e-6, 0.0], 3, 2, True),  # task (x, z): no single row is enough
        ([1e-5, 1e-6, 1e-7, 0.0], 3, 0, True),  # u itself predictable: no constraint
        ([0.5, 0.3, 0.2, 0.0], 3, 3, True),  # every candidate row is a task row
        ([0.5, 0.3, 0.01, 0.0], 3, 0, False),  # full rank only by its exact zero: not clear
        ([0.3, 0.01, 5e-5, 1e-5], 4, 2, True),  # a drop by 1/30 (E_1) is not clear; by 1/200 is
        ([0.3, 0.2, 0.1, 0.05], 4, 0, False),  # no clear drop
    ],
)
def test_the_rank_is_the_first_clear_drop(shares, R, rank, clear):
    r, c = read_shares(torch.tensor([shares], dtype=DT), R, 3)
    assert (int(r[0]), bool(c[0])) == (rank, clear)


@pytest.mark.parametrize("selection, rank", [("x", 1), ("xz", 2), ("zpsi", 2)])
def test_arm_task_rows_recovered_by_default(arm, selection, rank):
    """Jacobian rows as candidates, library defaults: the task rows of a one- and of a
    two-dimensional null space (task x: a 2-D null space, where step 1's u_ns is not
    determined and the paper's fit returned rank 2 in 10 of 10 trials), to rounding."""
    tr = arm.generate(selection, 20, 30, seed=0)
    te = arm.generate(selection, 20, 30, seed=1)
    m = tc.learn_constraints(tr.X, tr.U, groups=tr.traj, features=lambda q: arm.task(q)[1])
    assert m.rank == rank and bool(m.train_info.closed_form[0])
    assert float(tc.nppe(te.N, m.projection(te.X), te.pi, te.U)) < 1e-12
    assert float(tc.nnce(te.u_ns, m.null_space_component(te.X), te.U)) < 1e-3  # RBF regression


def test_unclear_reading_keeps_the_paper_fit(arm):
    """No task motion and 3 % noise: every subset leaves the noise (no clear drop; the full
    rank's exact zero does not count below TASK_MIN), and the fit is the paper's, to the bit."""
    g = torch.Generator().manual_seed(0)
    tr = arm.generate("xz", 10, 20, seed=0)
    U = tr.u_ns + 0.03 * tr.u_ns.std() * torch.randn(tr.U.shape, generator=g, dtype=DT)
    kw = dict(groups=tr.traj, features=lambda q: arm.task(q)[1], ns_basis=9, constraint_basis=4, max_iter=20)
    joint = tc.learn_constraints(tr.X, U, **kw)
    paper = tc.learn_constraints(tr.X, U, method="paper", **kw)
    assert not bool(joint.train_info.closed_form[0])
    assert joint.rank == paper.rank
    assert torch.equal(joint.projection(tr.X), paper.projection(tr.X))


def test_unclear_readings_with_a_loose_null_space_are_flagged(arm):
    """Where the subsets read nothing clearly the paper's rows stand on step 1's u_ns, which
    eq. (6) determines only for a 1-D null space: flagged (one AmbiguousRankWarning) where they
    leave a null space of >= 2 dimensions. Task x (a 2-D null space) under 10 % noise: rank 1,
    flagged. Under 3 % noise the paper's rows have rank 2 (true 1) and a 1-D null space, which
    this rule cannot tell from a right answer: not flagged (a known limit)."""
    tr = arm.generate("x", 10, 20, seed=0)
    kw = dict(groups=tr.traj, features=lambda q: arm.task(q)[1], ns_basis=9, constraint_basis=4, max_iter=20)
    for level, rank, flagged in ((0.1, 1, True), (0.03, 2, False)):
        g = torch.Generator().manual_seed(0)
        U = tr.U + level * tr.U.std() * torch.randn(tr.U.shape, generator=g, dtype=DT)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            m = tc.learn_constraints(tr.X, U, **kw)
        amb = m.train_info.ambiguous
        assert not bool(m.train_info.closed_form[0]) and m.rank == rank
        assert (amb is not None and bool(amb[0])) == flagged
        assert sum(isinstance(w.message, tc.AmbiguousRankWarning) for w in caught) == int(flagged)
    clear = tc.learn_constraints(tr.X, tr.U, **kw)  # noise-free: a clear reading, no flag
    amb = clear.train_info.ambiguous
    assert bool(clear.train_info.closed_form[0]) and (amb is None or not bool(amb[0]))


def test_batched_reading_is_each_problems_own(arm):
    """A batch of three task spaces reads each problem as it alone reads."""
    data = [arm.generate(s, 12, 25, seed=3) for s in ("x", "xz", "xpsi")]
    X = torch.stack([d.X for d in data])
    Un = torch.stack([d.U for d in data])
    Un = Un / Un.square().sum(-1).mean(-1).sqrt()[:, None, None]
    Phi = torch.stack([arm.task(d.X)[1] for d in data])
    groups = data[0].traj
    both = SubsetRows().fit(X, Un, Phi, groups, 3)
    assert both.rank.tolist() == [1, 2, 2] and bool(both.clear.all())
    for b in range(3):
        alone = SubsetRows().fit(X[b : b + 1], Un[b : b + 1], Phi[b : b + 1], groups, 3)
        assert torch.equal(alone.rank, both.rank[b : b + 1])
        torch.testing.assert_close(alone.share, both.share[b : b + 1], rtol=1e-9, atol=1e-30)


def test_too_many_candidate_rows_are_not_read():
    assert n_subsets(8, 8) == 256 and n_subsets(9, 9) == 512
    with pytest.raises(ValueError, match="more than 256 subsets"):
        SubsetRows().fit(
            torch.zeros(1, 30, 1, dtype=DT),
            torch.ones(1, 30, 2, dtype=DT),
            torch.ones(1, 30, 9, 2, dtype=DT),
            None,
            9,
        )


def test_a_clear_batch_skips_step_1(arm, monkeypatch):
    """Where every problem reads clearly the paper's fit (step 1, eq. 12) is not run; a clear
    problem gets the same model as in a batch with an unclear one (where it is run)."""
    from torch_constraints import trainer as trainer_module

    g = torch.Generator().manual_seed(0)
    clear = arm.generate("x", 12, 25, seed=2)
    noisy = clear.u_ns + 0.03 * clear.u_ns.std() * torch.randn(clear.U.shape, generator=g, dtype=DT)
    feats = lambda q: arm.task(q)[1]  # noqa: E731
    with pytest.warns(tc.AmbiguousRankWarning, match=r"1 of 2 problem\(s\) \(1\)"):  # the noisy one
        both = tc.learn_constraints(
            torch.stack([clear.X, clear.X]), torch.stack([clear.U, noisy]), groups=clear.traj, features=feats
        )
    assert both.train_info.closed_form.tolist() == [True, False]
    calls = []
    real = trainer_module.Trainer._fit
    monkeypatch.setattr(
        trainer_module.Trainer, "_fit", lambda self, *a, **k: calls.append(1) or real(self, *a, **k)
    )
    alone = tc.learn_constraints(clear.X, clear.U, groups=clear.traj, features=feats)
    assert calls == [] and alone.rank == 1 and bool(alone.train_info.closed_form[0])
    torch.testing.assert_close(alone.projection(clear.X), both[0].projection(clear.X), rtol=0, atol=1e-12)
