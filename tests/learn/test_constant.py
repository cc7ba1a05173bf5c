"""``method="joint"``'s closed form for constant constraints (torch_constraints.learn.constant):
null spaces of any dimension, targets per point and per trajectory, mixed units, and the
warning when the predictability spectrum does not decide the rank (issue 21)."""

from __future__ import annotations

import math
import warnings

import pytest
import torch

import torch_constraints as tc
from torch_constraints.learn.constant import NULL_MAX, RHO_FLOOR, TASK_MIN, ConstantRows, null_dimension
from torch_constraints.learn.rows import RowModel
from torch_constraints.learn.step1 import normalise
from torch_constraints.metrics import nppe
from torch_constraints.systems import synthetic, toy


def _fit(Q, S, policy, per, seed, n=400):
    kw = dict(policy=policy, per=per, system_seed=seed)
    tr = synthetic.constant_constraint(Q, S, n, seed=seed, **kw)
    te = synthetic.constant_constraint(Q, S, n, seed=100 + seed, **kw)
    groups = tr.traj if per == "trajectory" else None
    with warnings.catch_warnings():
        warnings.simplefilter("error", tc.AmbiguousRankWarning)  # these data decide the rank
        m = tc.learn_constraints(tr.X, tr.U, groups=groups, method="joint")
    return m, float(nppe(te.N, m.projection(te.X), te.pi, te.U))


@pytest.mark.parametrize(
    "Q, S, policy, per",
    [
        (3, 1, "linear", "point"),  # a 2-D null space: eq. (6) alone does not decide u_ns
        (3, 1, "nonlinear", "point"),
        (4, 2, "linear", "trajectory"),
        (7, 5, "linear", "point"),
    ],
)
def test_constant_constraint_of_any_null_dimension(Q, S, policy, per):
    """Defaults but ``method="joint"``, no u_ns handed in: the true rank and the null space."""
    m, e = _fit(Q, S, policy, per, seed=1)
    assert m.rank == S
    assert e <= 1e-2
    assert m.train_info.method == "joint"
    rho = m.train_info.predictability[0]
    assert bool((rho[: Q - S] <= NULL_MAX).all()) and bool((rho[Q - S :] >= TASK_MIN).all())


def test_nonlinear_policy_per_trajectory():
    """general.md's hardest constant case at its size (3-D, rank 1, nonlinear π, 60 roll-outs of
    10 steps, trial 0): the rank, the null space (NPPE within the issue's 1e-3) and no flag."""
    m, e = _fit(3, 1, "nonlinear", "trajectory", seed=0, n=600)
    assert m.rank == 1 and e <= 1e-3
    assert bool(m.train_info.closed_form[0])


def test_null_dimension_reads_the_largest_admissible_gap():
    """Hand-made spectra: the split goes into the largest ratio between admissible neighbours;
    a middle value within both bounds makes two readings of similar strength (ambiguous)."""
    rho = torch.tensor(
        [
            [1e-4, 2e-4, 0.9],  # two null directions, one task
            [0.6, 0.8, 1.0],  # all task
            [1e-5, 1e-4, 2e-4],  # all null
            [1e-3, 0.08, 1.0],  # the middle direction could be either (read as a task)
        ],
        dtype=torch.float64,
    )
    k, gap, amb = null_dimension(rho)
    assert k.tolist() == [2, 0, 3, 1]
    assert gap[0] == pytest.approx(math.log(0.9 / RHO_FLOOR))  # equally predictable below the floor
    assert amb.tolist() == [False, False, False, True]


def _ambiguous_data(noise, seed=0, n=800):
    """3-D data: one direction pure noise (a task), one predictable (null), and one whose
    unpredictable share ``noise**2 / (0.5 + noise**2)`` lies between the two."""
    g = torch.Generator().manual_seed(seed)
    X = 2 * torch.rand(n, 3, generator=g, dtype=torch.float64) - 1
    U = torch.stack(
        [
            torch.randn(n, generator=g, dtype=torch.float64),
            torch.sin(math.pi * X[:, 0]) + noise * torch.randn(n, generator=g, dtype=torch.float64),
            torch.cos(math.pi * X[:, 1]),
        ],
        1,
    )
    return X, U


def test_ambiguous_rank_warns_once_and_is_recorded():
    X, U = _ambiguous_data(0.2)
    with pytest.warns(tc.AmbiguousRankWarning, match="do not clearly decide the rank") as rec:
        m = tc.learn_constraints(X, U, method="joint")
    assert len([w for w in rec if issubclass(w.category, tc.AmbiguousRankWarning)]) == 1
    assert bool(m.train_info.ambiguous.all())
    # the clear version of the same data: no warning
    X, U = _ambiguous_data(0.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error", tc.AmbiguousRankWarning)
        m = tc.learn_constraints(X, U, method="joint")
    assert m.rank == 1 and not bool(m.train_info.ambiguous.any())


def test_no_warning_on_the_paper_toy():
    tr = toy.generate("sinusoidal", 150, trials=6, seed=2)
    with warnings.catch_warnings():
        warnings.simplefilter("error", tc.AmbiguousRankWarning)
        m = tc.learn_constraints(tr.X, tr.U, method="joint")
    assert m.ranks.tolist() == [1] * 6


def test_table1_sinusoidal_closed_form():
    """Table I's hardest policy, ``method="joint"``: rank 1 and test NPPE below the paper's mean
    (1.1e-4) in median; the paper's method on the same data is worse in median."""
    tr = toy.generate("sinusoidal", 150, trials=10, seed=2)
    te = toy.generate("sinusoidal", 150, trials=10, seed=1002, theta=tr.theta)
    m = tc.learn_constraints(tr.X, tr.U, method="joint")
    assert m.ranks.tolist() == [1] * 10
    e = nppe(te.N, m.projection(te.X), te.pi, te.U)
    assert float(e.median()) <= 1.1e-4
    p = tc.learn_constraints(tr.X, tr.U, method="paper")
    assert float(e.median()) < float(nppe(te.N, p.projection(te.X), te.pi, te.U).median())


def test_mixed_units_state_dependent_toy():
    """Table I's state-dependent toy with state column 1 in millimetres: the NPPE within 2x of
    the fit in the given units (the RBFs' per-column state scale)."""
    kw = dict(trials=2, constraint="state_dependent")
    tr, te = toy.generate("linear", 300, seed=21, **kw), toy.generate("linear", 300, seed=22, **kw)
    s = torch.tensor([1000.0, 1.0], dtype=torch.float64)
    e = []
    for k in (torch.ones(2, dtype=torch.float64), s):
        m = tc.learn_constraints(tr.X * k, tr.U, method="joint")
        assert m.ranks.tolist() == [1, 1]
        e.append(float(nppe(te.N, m.projection(te.X * k), te.pi, te.U).mean()))
    assert e[1] <= 2 * e[0] + 1e-6, e


def test_given_u_ns_uses_the_paper_rows():
    """With the true u_ns handed in eq. (6) is not needed: the paper's rows (method recorded)."""
    d = synthetic.constant_constraint(3, 1, 200, seed=3)
    m = tc.learn_constraints(d.X, d.U, null_space_component=d.u_ns, method="joint")
    assert m.train_info.method == "paper" and m.rank == 1


def test_closed_form_reading_does_not_depend_on_the_batch():
    """A problem's spectrum and rank are the same alone and in a batch whose other problems
    pick other basis sizes (the padded batch basis must not enter the residuals)."""
    from torch_constraints.learn.constant import ConstantRows
    from torch_constraints.learn.step1 import normalise

    sets = [
        synthetic.constant_constraint(3, 1, 600, policy="nonlinear", per="trajectory", system_seed=i, seed=i)
        for i in range(8)
    ]
    X = torch.stack([d.X for d in sets])
    Un = normalise(torch.stack([d.U for d in sets]))[0]
    groups = sets[0].traj
    batch = ConstantRows().fit(X, Un, groups, 3)
    assert len(set(batch.basis.width.tolist())) > 1  # the problems picked different bases
    for b in (0, 7):
        alone = ConstantRows().fit(X[b : b + 1], Un[b : b + 1], groups, 3)
        assert int(alone.rank[0]) == int(batch.rank[b])
        assert torch.allclose(alone.rho[0], batch.rho[b], rtol=1e-6, atol=1e-12)


def test_leave_one_group_out_residuals_are_reproducible():
    """Two calls give the same bits (the CPU's default lstsq driver did not)."""
    from torch_constraints.learn.predict import candidate_bases, loo_residuals
    from torch_constraints.learn.step1 import normalise

    d = synthetic.constant_constraint(4, 2, 400, per="trajectory", system_seed=0, seed=0)
    Un = normalise(d.U[None])[0]
    beta = next(candidate_bases(d.X[None], (50,), "auto", 0, (1.0,)))[1]
    first = loo_residuals(beta, Un, d.traj)
    assert all(torch.equal(first, loo_residuals(beta, Un, d.traj)) for _ in range(3))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_actions_in_fewer_directions_than_q(dtype):
    """Actions along one direction of Q = 2 (a singular u-covariance): the closed form reads a
    spectrum in float32 as in float64 (its Cholesky failed in float32: the long hypothesis
    profile's example, N = 2)."""
    X = torch.tensor([[0.3], [-0.8]], dtype=torch.float64)
    U = torch.tensor([[1.0, -0.4], [-0.5, 0.2]], dtype=torch.float64)
    m = tc.learn_constraints(X, U, dtype=dtype, ns_basis=1, constraint_basis=2)
    assert m.rank in (0, 1, 2) and bool(torch.isfinite(m.projection(X)).all())


@pytest.mark.parametrize("system, paper_rank, flagged", [(1, 3, True), (7, 2, False)])
def test_clear_reading_replaces_constant_rows_of_a_higher_rank(system, paper_rank, flagged):
    """A rank-1 constraint in 3-D, nonlinear π, 60 short roll-outs (general.md's trials 1 and 7):
    the paper's fit keeps constant rows of more task dimensions than the closed form clearly
    reads, and the reading replaces them with the true rank (trial 1's model spectrum has no
    clear gap: flagged)."""
    kw = dict(policy="nonlinear", per="trajectory", system_seed=system)
    tr = synthetic.constant_constraint(3, 1, 600, seed=system, **kw)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", tc.AmbiguousRankWarning)
        paper = tc.learn_constraints(tr.X, tr.U, groups=tr.traj, method="paper")
        m = tc.learn_constraints(tr.X, tr.U, groups=tr.traj)
    assert paper.rank == paper_rank and bool((paper.train_info.row_kind == 0).all())
    info = m.train_info
    assert m.rank == 1
    assert bool(info.ambiguous[0]) == flagged and bool(info.closed_form[0]) and not bool(info.heldout[0])
    assert bool((info.row_kind == 0).all())


def test_ridge_candidates_read_the_null_motion_of_unseen_roll_outs():
    """general.md's trial 1 (3-D, rank 1, nonlinear π, 60 roll-outs of 10 steps): no least-squares
    candidate predicts the second null direction of a held-out roll-out (it extrapolates where
    no other roll-out passes), so the reading is rank 2; the ridge candidates predict it and
    read the true rank 1."""
    tr = synthetic.constant_constraint(3, 1, 600, policy="nonlinear", per="trajectory", system_seed=1, seed=1)
    Un = normalise(tr.U[None])[0]
    plain = ConstantRows(ridges=(0.0,)).fit(tr.X[None], Un, tr.traj, 3)
    ridged = ConstantRows().fit(tr.X[None], Un, tr.traj, 3)
    assert int(plain.rank[0]) == 2 and float(plain.ridge[0]) == 0.0
    assert int(ridged.rank[0]) == 1 and float(ridged.ridge[0]) > 0
    assert float(ridged.null_rho()[0]) < 0.5 < float(plain.rho[0, 1])
    # the learnt task row is near the true one (NPPE is eq. 14's view of the same)
    a = torch.linalg.eigh(tr.N[0] if tr.N.ndim == 3 else tr.N)[1][:, 0]
    assert abs(float(ridged.rows[0, 0] @ a)) > 0.9


def test_disputed_reading_is_the_spectrum_s_clearly_larger_gap_elsewhere():
    """:meth:`ConstantFit.disputed` on hand-made spectra: a gap twice the reading's (in log)
    at a split with a null direction disputes it; a split of no null direction, or a gap only
    a little larger, does not."""
    from torch_constraints.learn.constant import ConstantFit

    def disputed(rho, rank, S_max=None):
        rho = torch.tensor([rho], dtype=torch.float64)
        B, Q = rho.shape
        return bool(
            ConstantFit(
                torch.tensor([rank]),
                torch.eye(Q)[None],
                None,
                None,
                rho,
                torch.tensor([False]),
                torch.zeros(1),
            ).disputed(S_max)[0]
        )

    # rank 2 read, but 2.53 -> 2.5e7 (log gap 16.1) dwarfs 0.005 -> 2.53 (6.2): rank 1 as likely
    assert disputed([0.005, 2.53, 2.5e7], 2)
    assert not disputed([0.005, 2.53, 2.5e7], 1)  # the reading is the largest gap
    assert not disputed([1e-6, 1e-5, 1.0], 1)
    # a rank the caller capped (max_rank=1) at a spectrum whose largest gap says rank 2
    assert disputed([1e-6, 1.0, 1.5], 1) and not disputed([1e-6, 1.0, 1.5], 1, S_max=1)
    # Fig. 4's N = 16: nothing predictable; the largest gap says "no null direction"
    assert not disputed([0.928, 2.58], 1)
    # a larger gap, but under twice the reading's: null_dimension's own tolerance
    assert not disputed([0.51, 6.91], 2)
    assert math.log(6.91 / 0.51) < 2 * math.log(0.51 / TASK_MIN)


def test_disputed_reading_flags_constant_rows_only(monkeypatch):
    """Where the closed form's spectrum disputes its reading, the rank is flagged if the final
    rows are constant (the closed form's kind of answer), not where the held-out reading made
    state-dependent rows; the fit itself is unchanged."""
    from torch_constraints.learn.constant import ConstantFit

    const = toy.generate("linear", 150, seed=3)
    state = toy.generate("linear", 500, seed=21, constraint="state_dependent")
    refs = [tc.learn_constraints(d.X, d.U) for d in (const, state)]
    monkeypatch.setattr(ConstantFit, "disputed", lambda self, S_max=None: torch.ones_like(self.ambiguous))
    with pytest.warns(tc.AmbiguousRankWarning, match="decide the rank of 1 of 1"):
        fits = [tc.learn_constraints(const.X, const.U)]
    fits.append(tc.learn_constraints(state.X, state.U))  # not flagged: no warning (pytest -W error)
    assert [bool(r.train_info.ambiguous[0]) for r in refs] == [False, False]
    assert bool(refs[1].train_info.heldout[0])  # state-dependent rows by the held-out reading
    assert [bool(m.train_info.ambiguous[0]) for m in fits] == [True, False]
    for d, r, m in zip((const, state), refs, fits, strict=True):
        assert torch.equal(m.projection(d.X), r.projection(d.X))


def test_noisy_toy_readings_that_agree_are_not_flagged():
    """Fig. 4's limit cycle at 5 % noise (seed 203): the closed form clearly reads rank 1 but
    does not explain the data to EXPLAINED_MAX (the noise), the paper's fit keeps one constant
    row, and the held-out reading is not clear (noise bounds how far the held-out share drops).
    The two readings agree, so the correct rank is not flagged (it was in 47 of 50 trials)."""
    d = toy.generate("limit_cycle", 150, trials=3, seed=203, noise=0.05)
    with warnings.catch_warnings():
        warnings.simplefilter("error", tc.AmbiguousRankWarning)
        m = tc.learn_constraints(d.X, d.U)
    info = m.train_info
    assert m.ranks.tolist() == [1, 1, 1]
    assert not bool(info.closed_form.any()) and not bool(info.heldout.any())
    E = info.heldout_share
    assert bool((E[:, 0] / E[:, 1] < 100).all())  # no rank drops the held-out share 100x
    assert float(tc.nppe(d.N, m.projection(d.X), d.pi, d.U).max()) < 0.05


def test_exact_closed_form_skips_the_papers_steps_in_a_mixed_batch():
    """A batch of a constant constraint (Table I's toy: the closed form is exact) and a
    state-dependent one (it is not): the first is the closed form with no step-1 solve, the
    second the paper's fit, each as it is alone (to rounding), in batch order."""
    a = toy.generate("limit_cycle", 150, trials=1, seed=2)
    b = toy.generate("limit_cycle", 150, trials=1, seed=2, constraint="state_dependent")
    X, U = torch.cat([b.X, a.X]), torch.cat([b.U, a.U])  # the exact problem second
    both = tc.learn_constraints(X, U)
    info = both.train_info
    assert info.closed_form.tolist() == [False, True]
    assert info.choice[1] == int(RowModel.CONSTANT)
    alone_a = tc.learn_constraints(a.X, a.U)
    assert alone_a.train_info.log == []  # no step-1 (or row) solve ran
    alone_b = tc.learn_constraints(b.X, b.U)
    assert both.ranks.tolist() == alone_b.ranks.tolist() + alone_a.ranks.tolist() == [1, 1]
    # to rounding: a batch of one takes torch's single-matrix kernels
    torch.testing.assert_close(both.projection(X)[1], alone_a.projection(a.X)[0], rtol=0, atol=1e-12)
    torch.testing.assert_close(both.projection(X)[0], alone_b.projection(b.X)[0], rtol=0, atol=1e-9)
    for tag, hist in info.log:  # the paper's histories: nan for the exact problem
        assert hist.shape[1] == 2 and bool(hist[:, 1].isnan().all()), tag
    assert float(nppe(a.N, both.projection(X)[1:], a.pi, a.U)) < 1e-10


@pytest.mark.parametrize("max_bytes", [0, 40_000, 2**30])
def test_width_groups_are_the_single_widths_to_the_bit(max_bytes):
    """``candidate_groups`` (widths of a placement batched, as the closed form reads them)
    gives the bases and features of ``candidate_bases`` one width at a time, to the bit, and
    the leave-one-out residuals of a group are each width's (one, some or all widths a group)."""
    from torch_constraints.learn.predict import candidate_bases, candidate_groups, loo_residuals
    from torch_constraints.learn.refine import REFINE_WIDTHS
    from torch_constraints.learn.step1 import normalise

    tr = toy.generate("sinusoidal", 150, trials=3, seed=2)
    Un = normalise(tr.U)[0]
    single = list(candidate_bases(tr.X, (16, 36), "auto", 0, REFINE_WIDTHS))
    grouped = [
        (c, b, loo_residuals(betas.flatten(0, 1), Un.repeat(len(cs), 1, 1), None).view(len(cs), *Un.shape)[i])
        for cs, betas in candidate_groups(tr.X, (16, 36), "auto", 0, REFINE_WIDTHS, max_bytes)
        for i, (c, b) in enumerate(zip(cs, betas, strict=True))
    ]
    assert len(grouped) == len(single) == 2 * 2 * len(REFINE_WIDTHS)  # sizes x placements x widths
    for (c1, b1), (c2, b2, r2) in zip(single, grouped, strict=True):
        assert torch.equal(c1.width, c2.width) and torch.equal(c1.centres, c2.centres)
        assert torch.equal(b1, b2)
        assert torch.equal(loo_residuals(b1, Un, None), r2)
