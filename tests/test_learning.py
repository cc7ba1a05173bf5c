"""End-to-end tests of :func:`torch_constraints.learn_constraints` (Alg. 2, §III-C rank
selection) on the toy system of §IV-A and on hand-made constant constraints."""

import math

import pytest
import torch

import torch_constraints as tc
from torch_constraints import trainer as trainer_module
from torch_constraints.learn import parallel
from torch_constraints.learn import selection as selection_module
from torch_constraints.metrics import nnce, npoe, nppe
from torch_constraints.systems import toy
from torch_constraints.systems.planar_arm import PlanarArm

DT = torch.float64


def _gen(seed):
    return torch.Generator().manual_seed(seed)


def _check_projector(Nm, rank_null, tol=1e-9):
    """``Nm (..., Q, Q)``: symmetric, idempotent, eigenvalues 0/1 with ``rank_null`` ones."""
    assert torch.allclose(Nm, Nm.transpose(-1, -2), atol=tol)
    assert torch.allclose(Nm @ Nm, Nm, atol=tol)
    ev = torch.linalg.eigvalsh(Nm)
    assert bool(((ev - ev.round()).abs() < tol).all())
    assert bool(((ev > 0.5).sum(-1) == rank_null).all())


# --------------------------------------------------------------------------- toy, linear pi
@pytest.fixture(scope="module")
def toy_linear():
    train = toy.generate("linear", 150, seed=1)[0]
    test = toy.generate("linear", 150, seed=11, theta=train.theta)[0]
    model = tc.learn_constraints(train.X, train.U)
    return train, test, model


def test_toy_projection_is_a_projector(toy_linear):
    train, test, model = toy_linear
    for X in (train.X, test.X):
        Nm = model.projection(X)
        assert Nm.shape == (150, 2, 2)
        assert Nm.dtype == DT
        _check_projector(Nm, 2 - model.rank)


def test_toy_constant_constraint_recovered(toy_linear):
    train, test, model = toy_linear
    assert model.rank == 1
    Nm = model.projection(test.X)
    assert float(nppe(test.N, Nm, test.pi, test.U)) < 1e-6
    assert float(npoe(Nm, test.u_ns, test.u_ts, test.U)) < 1e-6
    assert float(nnce(test.u_ns, model.null_space_component(test.X), test.U)) < 1e-4
    # The learnt row is the true a = (cos theta, sin theta) up to sign, at every point.
    A = model.constraint(test.X)
    assert A.shape == (150, 1, 2)
    a = torch.stack([torch.cos(train.theta), torch.sin(train.theta)])
    assert float((1 - (A[:, 0] @ a).abs()).abs().max()) < 1e-6
    # eq. (10) after 0, 1, 2 rows: the kept row lowers it, the second would not.
    e = model.eq10
    assert e.shape == (3,)
    assert float(e[1]) < 1e-3 * float(e[0])
    assert math.isnan(float(e[2])) or float(e[2]) > float(e[1])


def test_same_seed_same_model(toy_linear):
    train, test, model = toy_linear
    again = tc.learn_constraints(train.X, train.U)
    assert torch.equal(again.projection(test.X), model.projection(test.X))
    assert torch.equal(again.null_space_component(test.X), model.null_space_component(test.X))


# --------------------------------------------------------------------------- 3-D, rank 2
def _const_3d(n, seed, A, task=True, null=True):
    """``u = A^+ b + N pi`` with constant orthonormal ``A (S, 3)`` (so ``A^+ = A^T``), ``b``
    random per point and ``pi`` a linear field of ``x in [-1, 1]^3``."""
    g = _gen(seed)
    X = 2 * torch.rand(n, 3, generator=g, dtype=DT) - 1
    b = torch.randn(n, A.shape[0], generator=g, dtype=DT)
    L = torch.tensor([[1.0, -2.0, 0.5], [0.3, 1.0, -1.0], [-1.0, 0.5, 2.0]], dtype=DT)
    pi = X @ L.T + torch.tensor([0.5, -1.0, 0.3], dtype=DT)
    Nm = torch.eye(3, dtype=DT) - A.T @ A
    U = (b @ A if task else 0) + (pi @ Nm.T if null else 0)
    return X, U, pi, Nm.expand(n, 3, 3)


@pytest.fixture(scope="module")
def rank2_data():
    A = torch.linalg.qr(torch.randn(3, 2, generator=_gen(3), dtype=DT))[0].T  # (2, 3)
    return A, _const_3d(300, 1, A), _const_3d(300, 2, A)


def test_3d_rank2_constant_constraint(rank2_data):
    A, (X, U, _, _), (Xt, Ut, pit, Nt) = rank2_data
    # Constant rows (constraint_basis=1) keep this test fast; the state-dependent row model is
    # exercised on the toy above and below.
    model = tc.learn_constraints(X, U, ns_basis=27, constraint_basis=1)
    assert model.rank == 2
    Nm = model.projection(Xt)
    _check_projector(Nm, 1)
    # Measured NPPE 3e-11..3e-10 over 5 random A (this one: 2.8e-10); 1e-7 leaves > 300x.
    assert float(nppe(Nt, Nm, pit, Ut)) < 1e-7
    # The learnt rows span the true row space (the residual is the sine of the angle between
    # the two, ~1e-5 here, consistent with the NPPE).
    At = model.constraint(Xt)
    assert At.shape == (300, 2, 3)
    assert float((At - At @ A.T @ A).abs().max()) < 1e-4


def test_3d_rank2_auto_basis(rank2_data):
    A, (X, U, _, _), (Xt, Ut, pit, Nt) = rank2_data
    # 160 points: "auto" tries the k-means sizes up to N / 4 (10 and 20), keeping this fast.
    model = tc.learn_constraints(X[:160], U[:160], ns_basis="auto", constraint_basis=1)
    assert model.rank == 2
    assert model.config["ns_basis"] in (10, 20)  # the k-means candidates for P = 3, N = 160
    # Measured 4e-9..9e-8 over 5 random A (this one: 6e-9); 1e-6 leaves >= 10x.
    assert float(nppe(Nt, model.projection(Xt), pit, Ut)) < 1e-6


def test_max_rank_caps_rows(rank2_data):
    A, (X, U, _, _), (Xt, _, _, _) = rank2_data
    model = tc.learn_constraints(X[:150], U[:150], ns_basis=27, constraint_basis=1, max_rank=1)
    assert model.rank == 1
    assert model.eq10.shape == (2,)
    At = model.constraint(Xt)
    assert At.shape == (300, 1, 3)
    # The one row kept lies in the true row space (a direction of the task space).
    assert float((At - At @ A.T @ A).abs().max()) < 1e-4
    _check_projector(model.projection(Xt), 2)


def test_max_rank_zero_gives_identity():
    d = toy.generate("linear", 100, seed=4)[0]
    model = tc.learn_constraints(d.X, d.U, max_rank=0)
    assert model.rank == 0
    assert model.constraint(d.X).shape == (100, 0, 2)
    assert torch.equal(model.projection(d.X), torch.eye(2, dtype=DT).expand(100, 2, 2))


# --------------------------------------------------------------------------- degenerate ranks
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
    X, U, _, _ = _const_3d(120, 7, A, null=False)
    model = tc.learn_constraints(X, U, ns_basis=10, constraint_basis=1)
    assert model.rank == 3
    assert float(model.projection(X).abs().max()) < 1e-6


# --------------------------------------------------------------------------- state-dependent
SD_SEEDS = 3  # the acceptance asks for the median over 20 trials; 20 take ~50 s on 2 cores


@pytest.fixture(scope="module")
def state_dependent():
    train = toy.generate("linear", 500, trials=SD_SEEDS, seed=21, constraint="state_dependent")
    test = toy.generate("linear", 500, trials=SD_SEEDS, seed=22, constraint="state_dependent")
    return train, test


def test_state_dependent_constraint_default_options(state_dependent):
    train, test = state_dependent
    model = tc.learn_constraints(train.X, train.U, ns_basis=36)
    assert model.ranks.tolist() == [1] * SD_SEEDS
    e = nppe(test.N, model.projection(test.X), test.pi, test.U)
    assert float(e.median()) <= 1e-4


def test_state_dependent_constraint_without_row_ridge(state_dependent):
    train, test = state_dependent
    model = tc.learn_constraints(train.X, train.U, ns_basis=36, row_ridge=0.0)
    assert model.ranks.tolist() == [1] * SD_SEEDS
    Nm = model.projection(test.X)
    _check_projector(Nm, 1)
    # Measured over 5 x 3 trials: median 1.7e-5, max 1.2e-4 (this batch: max 1.8e-5). The
    # acceptance bar is on the median (1e-4); the max gets a looser 5e-4.
    e = nppe(test.N, Nm, test.pi, test.U)
    assert float(e.median()) <= 1e-4
    assert float(e.max()) <= 5e-4
    # The learnt row follows the true state-dependent direction (up to sign).
    cos = (model.constraint(test.X)[:, :, 0] * test.A[:, :, 0]).sum(-1).abs()
    assert float(cos.min()) > 0.99


def test_row_ridge_auto_keeps_a_turning_row(state_dependent):
    """A fixed ridge stops the state-dependent row from turning (wrong rank); "auto" sees it
    on held-out eq. (10) and picks no ridge, with the results of no ridge."""
    train, test = state_dependent
    fixed = tc.learn_constraints(train.X, train.U, ns_basis=36, row_ridge=1e-4)
    assert (fixed.ranks != 1).any()
    auto = tc.learn_constraints(train.X, train.U, ns_basis=36, row_ridge="auto")
    assert auto.ranks.tolist() == [1] * SD_SEEDS
    assert auto.train_info.row_ridge.tolist() == [0.0] * SD_SEEDS
    assert float(nppe(test.N, auto.projection(test.X), test.pi, test.U).median()) <= 1e-4


def test_row_ridge_auto_per_problem_equals_fixed_ridges():
    """Problems of one batch get their own ridge; each equals the fit with that ridge fixed."""
    tr = toy.generate("sinusoidal", 150, trials=6, seed=4)
    auto = tc.learn_constraints(tr.X, tr.U, row_model="rbf", row_ridge="auto")
    ridges = auto.train_info.row_ridge
    assert set(ridges.tolist()) == {0.0, 1e-4}  # measured: 3 of these 6 get the ridge
    for b in range(6):
        one = tc.learn_constraints(tr.X[b], tr.U[b], row_model="rbf", row_ridge=float(ridges[b]))
        torch.testing.assert_close(auto[b].projection(tr.X[b]), one.projection(tr.X[b]), atol=1e-6, rtol=0)


def test_row_ridge_auto_batched_ridges_equal_one_grow_per_ridge(monkeypatch):
    """The ridges' grows batched as copies of the problems give what one grow per ridge gives:
    the same ridges, ranks and rows, to the bit (both state-dependent row models of Q = 3)."""
    arm = PlanarArm()
    d = arm.generate("xz", n_traj=6, n_steps=20, seed=2)
    X, U = d.X.reshape(2, -1, 3), d.U.reshape(2, -1, 3)
    kw = dict(centres="kmeans", ns_basis=16, row_model="auto", row_ridge="auto")
    batched = tc.learn_constraints(X, U, **kw)
    monkeypatch.setattr(selection_module, "one_chunk", lambda *a: False)
    apart = tc.learn_constraints(X, U, **kw)
    assert torch.equal(batched.train_info.row_ridge, apart.train_info.row_ridge)
    assert torch.equal(batched.ranks, apart.ranks)
    assert torch.equal(batched.projection(X), apart.projection(X))


def test_successive_halving_of_step1_candidates():
    """``select_keep``: keeping every candidate is the plain selection (the same model); keeping
    two still recovers a known constant constraint."""
    tr = toy.generate("limit_cycle", 150, trials=4, seed=6)
    te = toy.generate("limit_cycle", 150, trials=4, seed=7, theta=tr.theta)
    plain = tc.learn_constraints(tr.X, tr.U)
    every = tc.learn_constraints(tr.X, tr.U, select_keep=16)  # 4 widths x 4 starts
    assert torch.equal(plain.projection(te.X), every.projection(te.X))
    two = tc.learn_constraints(tr.X, tr.U, select_keep=2)
    assert two.ranks.tolist() == [1] * 4
    assert float(nppe(te.N, two.projection(te.X), te.pi, te.U).max()) < 1e-5


def _same_fit(a, b, X):
    """Two fits give the same model and training record, to the bit."""
    assert torch.equal(a.ranks, b.ranks)
    for f in ("projection", "constraint"):
        assert torch.equal(getattr(a, f)(X), getattr(b, f)(X)), f
    ia, ib = a.train_info, b.train_info
    for k in ("eq10", "ns_cost", "row_kind", "choice", "row_ridge"):
        assert torch.equal(getattr(ia, k).nan_to_num(7.0), getattr(ib, k).nan_to_num(7.0)), k


@pytest.mark.parametrize(
    "options",
    [
        {"row_ridge": "auto"},  # both row ridges grown, per-problem row models
        {"ns_basis": "auto", "objective": "eq10"},  # one basis size for the whole batch
        {"features": "phi"},  # Alg. 1 on the arm
        {"null_space_component": "true"},  # step 1 skipped
    ],
    ids=["ridge-auto", "ns-auto", "alg1", "given-u_ns"],
)
def test_batch_split_over_threads_equals_one_batched_solve(options):
    """``workers``: parts of a batch in threads give each problem the model of one batched
    solve, to the bit (every solve here is in one chunk of points; mutation-checked: a part
    that took another problem's data or seed fails it), and torch's thread count is restored."""
    if "features" in options or "null_space_component" in options:
        arm = PlanarArm()
        ds = [arm.generate("xz", n_traj=5, n_steps=16, seed=s) for s in range(4)]
        X, U = torch.stack([d.X for d in ds]), torch.stack([d.U for d in ds])
        kw = {"centres": "kmeans", "ns_basis": 10, "constraint_basis": 6}
        if "features" in options:
            kw["features"] = lambda x: arm.task(x)[1]
        else:
            kw["null_space_component"] = torch.stack([d.u_ns for d in ds])
    else:
        tr = toy.generate("limit_cycle", 60, trials=4, seed=8)
        X, U, kw = tr.X, tr.U, dict(options)
    threads = torch.get_num_threads()
    one = tc.learn_constraints(X, U, workers=1, **kw)
    # parts of two problems (a part of one runs torch's single-matrix kernels: rounding apart)
    split = tc.learn_constraints(X, U, workers=2, **kw)
    assert torch.get_num_threads() == threads
    _same_fit(one, split, X)
    if "null_space_component" not in kw:
        assert torch.equal(one.null_space_component(X), split.null_space_component(X))


def test_batch_split_errors_and_worker_count(monkeypatch):
    tr = toy.generate("linear", 40, trials=4, seed=9)
    with pytest.raises(ValueError, match="workers"):
        tc.learn_constraints(tr.X, tr.U, workers=0)
    with pytest.raises(ValueError, match="workers"):
        tc.learn_constraints(tr.X, tr.U, workers="many")
    n = parallel.SPLIT_MIN_PROBLEMS
    monkeypatch.setattr(torch, "get_num_threads", lambda: 2)
    assert parallel.n_workers("auto", torch.zeros(2 * n, 3, 2)) == 2
    assert parallel.n_workers("auto", torch.zeros(2 * n - 1, 3, 2)) == 1  # small batches: one solve
    monkeypatch.undo()
    assert parallel.n_workers(8, torch.zeros(3, 3, 2)) == 3  # at most B

    # an error in a worker thread reaches the caller, and the thread count is restored
    threads = torch.get_num_threads()
    fit = trainer_module.Trainer._fit

    def fail_on_last(self, stages, X, *a):
        if X.shape[0] == 1:
            raise FloatingPointError("boom")
        return fit(self, stages, X, *a)

    monkeypatch.setattr(trainer_module.Trainer, "_fit", fail_on_last)
    with pytest.raises(FloatingPointError, match="boom"):
        tc.learn_constraints(tr.X[:3], tr.U[:3], workers=3)
    assert torch.get_num_threads() == threads


def test_merged_logs_of_batch_parts():
    """The logs of two parts become one log over all problems: entries of a tag joined in
    order, ``nan`` where a part has none or stopped earlier."""
    h = lambda T, B, C, v: torch.full((T, B, C), float(v))  # noqa: E731
    a = [("step1", h(3, 2, 1, 1)), ("rows/r0", h(2, 2, 2, 2)), ("rows/r0", h(1, 2, 1, 3))]
    b = [("step1", h(5, 1, 1, 4)), ("rows/refine", h(2, 1, 1, 5))]
    out = parallel.merge_logs([a, b], [2, 1])
    assert [t for t, _ in out] == ["step1", "rows/r0", "rows/r0", "rows/refine"]
    step1 = out[0][1]
    assert step1.shape == (5, 3, 1)
    assert bool((step1[:3, :2] == 1).all()) and bool(step1[3:, :2].isnan().all())
    assert bool((step1[:, 2] == 4).all())
    r0 = out[1][1]
    assert r0.shape == (2, 3, 2) and bool((r0[:, :2] == 2).all()) and bool(r0[:, 2].isnan().all())
    assert bool((out[2][1][:, :2] == 3).all())
    refine = out[3][1]
    assert bool(refine[:, :2].isnan().all()) and bool((refine[:, 2] == 5).all())


# --------------------------------------------------------------------------- other paths
def test_precomputed_null_space_component(toy_linear):
    train, test, _ = toy_linear
    model = tc.learn_constraints(train.X, train.U, null_space_component=train.u_ns)
    assert model.rank == 1
    assert float(nppe(test.N, model.projection(test.X), test.pi, test.U)) < 1e-8
    with pytest.raises(RuntimeError):
        model.null_space_component(test.X)


def test_objective_eq8(toy_linear):
    train, test, _ = toy_linear
    model = tc.learn_constraints(train.X, train.U, objective="eq8")
    assert model.rank == 1
    assert float(nppe(test.N, model.projection(test.X), test.pi, test.U)) < 1e-6


def test_solver_lbfgs(toy_linear):
    train, test, _ = toy_linear
    # A fixed u_ns width and constant rows: LBFGS runs problem by problem, and the width search
    # (5 candidates) and the row-model choice would make this test slow (~15 s).
    model = tc.learn_constraints(train.X, train.U, solver="lbfgs", ns_width=1.0, constraint_basis=1)
    assert model.rank == 1
    # Measured 3e-10..4.6e-6 over 5 toy seeds (this one: 4e-9): LBFGS stops less tightly than LM.
    assert float(nppe(test.N, model.projection(test.X), test.pi, test.U)) < 1e-5


# --------------------------------------------------------------------------- batches
def test_batched_problems():
    train = toy.generate("linear", 120, trials=3, seed=31)
    test = toy.generate("linear", 80, trials=3, seed=32, theta=train.theta)
    model = tc.learn_constraints(train.X, train.U)
    assert model.batched and len(model) == 3
    assert model.ranks.shape == (3,)
    assert model.ranks.tolist() == [1, 1, 1]
    with pytest.raises(AttributeError):
        _ = model.rank
    Nm = model.projection(test.X)
    assert Nm.shape == (3, 80, 2, 2)
    assert model.null_space_component(test.X).shape == (3, 80, 2)
    assert model.constraint(test.X).shape == (3, 80, 1, 2)
    e = nppe(test.N, Nm, test.pi, test.U)
    assert e.shape == (3,)
    assert float(e.max()) < 1e-6
    for b in range(3):
        mb = model[b]
        assert not mb.batched and mb.rank == int(model.ranks[b])
        assert torch.allclose(mb.projection(test.X[b]), Nm[b], rtol=0, atol=1e-14)
        assert torch.allclose(
            mb.null_space_component(test.X[b]),
            model.null_space_component(test.X)[b],
            rtol=0,
            atol=1e-14,
        )
    assert torch.equal(model[-1].projection(test.X[2]), model[2].projection(test.X[2]))
    with pytest.raises(IndexError):
        model[3]
    # A batched model wants (B, N, P) with the same B.
    with pytest.raises(ValueError, match="X"):
        model.projection(test.X[0])
    with pytest.raises(ValueError):
        model.projection(test.X[:2])


def test_batched_problem_matches_alone():
    # The first 3 trials of a 20-trial draw (a draw of 3 trials gives other data).
    train = toy.generate("sinusoidal", 150, trials=20, seed=1)[:3]
    test = toy.generate("sinusoidal", 150, trials=3, seed=101, theta=train.theta)
    batched = tc.learn_constraints(train.X, train.U)
    b = 2
    alone = tc.learn_constraints(train.X[b], train.U[b])
    e_batch = float(nppe(test.N[b], batched[b].projection(test.X[b]), test.pi[b], test.U[b]))
    e_alone = float(nppe(test.N[b], alone.projection(test.X[b]), test.pi[b], test.U[b]))
    assert e_batch <= 2 * e_alone + 1e-9
    assert torch.allclose(batched[b].projection(test.X[b]), alone.projection(test.X[b]), atol=1e-4)
