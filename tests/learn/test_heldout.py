"""Algorithm 2 under the joint method (torch_constraints.learn.heldout): state-dependent rows
and the rank by held-out eq. (10), where step 1's u_ns is in doubt (issue 21)."""

from __future__ import annotations

import warnings

import pytest
import torch

import torch_constraints as tc
from torch_constraints.learn.heldout import HeldOutResiduals
from torch_constraints.learn.predict import loo_residuals
from torch_constraints.systems import synthetic
from torch_constraints.systems.planar_arm import PlanarArm

DT = torch.float64


@pytest.mark.parametrize("grouped", [False, True])
def test_residual_map_is_the_held_out_regression(grouped):
    """The prebuilt map gives loo_residuals' leave-one-out / leave-one-group-out residuals,
    for groups of unequal sizes too."""
    g = torch.Generator().manual_seed(0)
    N, M = 90, 12
    beta = torch.rand(N, M, generator=g, dtype=DT)
    Y = torch.randn(N, 3, generator=g, dtype=DT)
    groups = torch.randint(0, 7, (N,), generator=g) if grouped else None
    want = loo_residuals(beta[None], Y[None], groups)[0]
    torch.testing.assert_close(HeldOutResiduals(beta, groups)(Y), want, rtol=1e-9, atol=1e-12)


def test_curve_normal_with_small_task_motion():
    """A state-dependent row whose task motion is a tenth of the null-space motion: the
    paper's steps returned rank 0 or rows 5-8 % off in NPPE (eq. 6 prefers u_ns = u); the
    held-out reading finds rank 1 and NPPE below 2e-2."""
    tr = synthetic.curve_normal(400, seed=3)
    te = synthetic.curve_normal(400, seed=1003)
    m = tc.learn_constraints(tr.X, tr.U)
    assert m.rank == 1 and bool(m.train_info.heldout[0])
    assert not bool(m.train_info.closed_form[0]) and not bool(m.train_info.ambiguous[0])
    assert float(tc.nppe(te.N, m.projection(te.X), te.pi, te.U)) < 2e-2
    share = m.train_info.heldout_share[0]
    assert float(share[1]) <= 1e-2 * float(share[0])  # the clear drop that decided the rank


def test_arm_task_x_by_algorithm_2():
    """The planar arm with the task x alone (a 2-D null space), no candidate rows: the
    closed form reads a constant row (NPPE ~0.3) and the paper's fit follows eq. (6)'s
    undetermined u_ns; the held-out reading recovers the state-dependent row."""
    arm = PlanarArm()
    tr = arm.generate("x", 50, 50, seed=0)  # Table II's size: on 20 x 40 the row varies too little
    te = arm.generate("x", 50, 50, seed=1)
    m = tc.learn_constraints(tr.X, tr.U, groups=tr.traj)
    assert m.rank == 1 and bool(m.train_info.heldout[0])
    assert float(tc.nppe(te.N, m.projection(te.X), te.pi, te.U)) < 1e-2


def test_one_dimensional_null_space_keeps_the_paper_fit():
    """Task (x, z) of the planar arm (a 1-D null space, a large task motion: eq. 6 determines
    u_ns): not read, the fit is the paper's to the bit."""
    arm = PlanarArm()
    tr = arm.generate("xz", 10, 20, seed=0)
    kw = dict(groups=tr.traj, ns_basis=9, constraint_basis=4, max_iter=20)
    joint = tc.learn_constraints(tr.X, tr.U, **kw)
    paper = tc.learn_constraints(tr.X, tr.U, method="paper", **kw)
    assert not bool(joint.train_info.heldout[0]) and not bool(joint.train_info.closed_form[0])
    assert torch.equal(joint.projection(tr.X), paper.projection(tr.X))


def test_constant_rows_option_skips_the_reading():
    """``row_model="constant"`` asks for constant rows: no state-dependent reading."""
    tr = synthetic.curve_normal(200, seed=0)
    m = tc.learn_constraints(tr.X, tr.U, row_model="constant")
    assert not bool(m.train_info.heldout.any())
    assert bool((m.train_info.row_kind == 0).all())


def test_no_task_motion_warns_and_keeps_the_paper_fit():
    """No task motion and 3 % noise: no rank drops the held-out share clearly, so the data do
    not decide the rank; one warning, and the fit is the paper's to the bit."""
    arm = PlanarArm()
    g = torch.Generator().manual_seed(0)
    tr = arm.generate("xz", 10, 20, seed=0)
    U = tr.u_ns + 0.03 * tr.u_ns.std() * torch.randn(tr.U.shape, generator=g, dtype=DT)
    kw = dict(groups=tr.traj, ns_basis=9, constraint_basis=4, max_iter=20)
    with pytest.warns(tc.AmbiguousRankWarning, match="do not clearly decide the rank"):
        joint = tc.learn_constraints(tr.X, U, **kw)
    paper = tc.learn_constraints(tr.X, U, method="paper", **kw)
    info = joint.train_info
    assert bool(info.ambiguous[0]) and not bool(info.heldout[0])
    share = info.heldout_share[0]
    assert not bool((share[1:3] <= 1e-2 * share[:2]).any())  # no clear drop below full rank
    assert torch.equal(joint.projection(tr.X), paper.projection(tr.X))


def test_batched_reading_is_each_problems_own():
    """Problems in one batch get the rows, rank and u_ns they get alone (to rounding: the
    batched basis evaluation of the joint method's fits already differed by ~4e-11), whether
    the reading made their fit or was unclear (300 points: seed 3 is, and warns); and the
    reading is repeatable to the bit."""
    data = [synthetic.curve_normal(300, seed=s) for s in (3, 4)]
    X = torch.stack([d.X for d in data])
    U = torch.stack([d.U for d in data])
    with pytest.warns(tc.AmbiguousRankWarning):
        both = tc.learn_constraints(X, U)
    assert both.train_info.heldout.tolist() == [False, True]
    again = tc.learn_constraints(X[1:2], U[1:2])
    for b in range(2):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", tc.AmbiguousRankWarning)
            alone = tc.learn_constraints(X[b : b + 1], U[b : b + 1])
        assert alone.ranks.tolist() == [int(both.ranks[b])]
        Nb = alone.projection(X[b : b + 1])[0]
        torch.testing.assert_close(Nb, both.projection(X)[b], rtol=0, atol=1e-9)
        torch.testing.assert_close(
            alone.null_space_component(X[b : b + 1])[0], both.null_space_component(X)[b], rtol=0, atol=1e-9
        )
    assert torch.equal(again.projection(X[1:2]), alone.projection(X[1:2]))


def test_reading_runs_on_the_selection_subsample(monkeypatch):
    """Above ``select_points`` the reading (candidate bases, k-means, residual maps) runs on the
    model-selection subsample, as the other stages do: at N = 10^5 it ran on all points (k-means
    and the residual maps were 47 of the fit's 61 s); the rank is still read."""
    from torch_constraints.learn import heldout

    seen = []
    init = heldout._Problem.__init__

    def spy(self, opts, X, Un, beta_c, groups):
        seen.append(Un.shape[0])
        init(self, opts, X, Un, beta_c, groups)

    monkeypatch.setattr(heldout._Problem, "__init__", spy)
    tr = synthetic.curve_normal(1200, seed=4)
    te = synthetic.curve_normal(400, seed=1004)
    m = tc.learn_constraints(tr.X, tr.U, select_points=400)
    assert seen == [400] and bool(m.train_info.heldout[0]) and m.rank == 1
    assert float(tc.nppe(te.N, m.projection(te.X), te.pi, te.U)) < 5e-2
