"""The learning loop end to end (torch_constraints.trainer, through
:func:`torch_constraints.learn_constraints`): known constraints recovered on the toy system and in
3-D, determinism, batches against single problems, magnitudes and float32, and data whose
null-space or task part vanishes at some points."""

import math

import numpy as np
import pytest
import torch
from helpers import FAST, assert_finite_projector, assert_projector

import torch_constraints as tc
from torch_constraints.metrics import nnce, npoe, nppe
from torch_constraints.systems import toy

DT = torch.float64


# --------------------------------------------------------------------------- known constraints
def test_toy_projection_is_a_projector(toy_linear):
    train, test, model = toy_linear
    for X in (train.X, test.X):
        Nm = model.projection(X)
        assert Nm.shape == (150, 2, 2)
        assert Nm.dtype == DT
        assert_projector(Nm, 2 - model.rank)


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


def test_3d_rank2_constant_constraint(rank2_data):
    A, (X, U, _, _), (Xt, Ut, pit, Nt) = rank2_data
    # Constant rows (constraint_basis=1) keep this test fast; the state-dependent row model is
    # exercised on the toy above and below.
    model = tc.learn_constraints(X, U, ns_basis=27, constraint_basis=1)
    assert model.rank == 2
    Nm = model.projection(Xt)
    assert_projector(Nm, 1)
    # Measured NPPE 3e-11..3e-10 over 5 random A (this one: 2.8e-10); 1e-7 leaves > 300x.
    assert float(nppe(Nt, Nm, pit, Ut)) < 1e-7
    # The learnt rows span the true row space (the residual is the sine of the angle between
    # the two, ~1e-5 here, consistent with the NPPE).
    At = model.constraint(Xt)
    assert At.shape == (300, 2, 3)
    assert float((At - At @ A.T @ A).abs().max()) < 1e-4


# --------------------------------------------------------------------------- other paths
def test_precomputed_null_space_component(toy_linear):
    train, test, _ = toy_linear
    model = tc.learn_constraints(train.X, train.U, null_space_component=train.u_ns)
    assert model.rank == 1
    assert float(nppe(test.N, model.projection(test.X), test.pi, test.U)) < 1e-8
    with pytest.raises(RuntimeError):
        model.null_space_component(test.X)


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


# --------------------------------------------------------------------------- determinism
def _state_equal(a, b, where="state"):
    assert type(a) is type(b), where
    if isinstance(a, torch.Tensor):
        assert a.dtype == b.dtype and a.shape == b.shape and torch.equal(a, b), where
    elif isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for k in a:
            _state_equal(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, list):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _state_equal(x, y, f"{where}[{i}]")
    else:
        assert a == b, where


@pytest.mark.parametrize(
    "case",
    ["alg2", "alg1", "batched", "lbfgs", "auto_basis", "float32"],
)
def test_same_seed_bitwise_identical(case):
    """Two calls with the same seed give bitwise-identical models on the CPU: every tensor of
    ``state()`` and every prediction (constraint, projection, u_ns)."""
    d = toy.generate("limit_cycle", 60, trials=2 if case == "batched" else 1, seed=3)
    X, U = (d.X, d.U) if case == "batched" else (d.X[0], d.U[0])
    kw = dict(ns_basis=9, constraint_basis=4, seed=5, **FAST)
    if case == "alg1":
        kw["features"] = lambda Xf: (
            torch.eye(2, dtype=Xf.dtype) + 0.2 * Xf[:, :, None] * torch.ones(2, dtype=Xf.dtype)
        )
    elif case == "lbfgs":
        kw["solver"] = "lbfgs"
    elif case == "auto_basis":
        kw.update(ns_basis="auto", centres="kmeans")
    elif case == "float32":
        kw["dtype"] = torch.float32
    a, b = tc.learn_constraints(X, U, **kw), tc.learn_constraints(X, U, **kw)
    _state_equal(a.state(), b.state())
    Xe = X + 0.05
    for f in ("constraint", "projection", "null_space_component"):
        assert torch.equal(getattr(a, f)(Xe), getattr(b, f)(Xe)), f
    if case == "alg1":
        assert torch.equal(a.selection(Xe), b.selection(Xe))
    # and a different seed is a different computation (the seed is used; compared on the
    # paper's path: the default's closed form on a grid basis makes no random choice)
    a, c = (tc.learn_constraints(X, U, **dict(kw, seed=s, method="paper")) for s in (5, 6))
    assert not all(
        torch.equal(x, y) for x, y in zip(a.state()["ns"].values(), c.state()["ns"].values(), strict=True)
    )


# --------------------------------------------------------------------------- vanishing parts
def _toy_with_zero_parts(seed, n=150):
    """Limit-cycle toy data (constant constraint a) where ``u_ns ~ 0`` or ``u_ts = 0``:
    30 % of the states lie within 0.05 of the origin, where ``pi`` (smooth) vanishes, the
    first 5 exactly at it; ``b = 0`` (``u_ts = 0``) at half the points, picked at random
    (``b`` is arbitrary per point); so ``u = 0`` at some points."""
    d = toy.generate("limit_cycle", n, seed=seed)[0]
    g = torch.Generator().manual_seed(seed + 50)
    k = int(0.3 * n)
    r = 0.05 * torch.rand(k, generator=g, dtype=torch.float64).sqrt()
    r[:5] = 0
    ph = 2 * math.pi * torch.rand(k, generator=g, dtype=torch.float64)
    X = d.X.clone()
    X[:k] = torch.stack([r * torch.cos(ph), r * torch.sin(ph)], -1)
    a = d.A[:, 0]
    b = 0.1 * (4 * torch.rand(n, generator=g, dtype=torch.float64) - 2 - (a * X).sum(-1))
    b = torch.where(torch.rand(n, generator=g) < 0.5, 0.0, b)
    b[:5] = 0
    u_ts = a * b[:, None]
    u_ns = torch.einsum("nij,nj->ni", d.N, toy.toy_policy("limit_cycle", X))
    return X, u_ts + u_ns, u_ns, u_ts, d.theta


def test_points_with_zero_null_space_or_task_part():
    """Points where u_ns ~ 0 (pi vanishes smoothly), u_ts = 0 or u = 0: rank 1 and test NPPE
    below 1e-4 (measured ~1e-6; clean data 3.6e-9), finite u_ns everywhere."""
    X, U, u_ns, u_ts, theta = _toy_with_zero_parts(1)
    assert int((U.norm(dim=-1) == 0).sum()) >= 5
    assert float((u_ns.norm(dim=-1) < 0.05).float().mean()) >= 0.3
    assert float((u_ts.norm(dim=-1) == 0).float().mean()) >= 0.4
    te = toy.generate("limit_cycle", 200, seed=2, theta=theta)[0]
    m = tc.learn_constraints(X, U)
    assert m.rank == 1
    Nm = m.projection(te.X)
    assert_finite_projector(Nm)
    assert float(nppe(te.N, Nm, te.pi, te.U)) < 1e-4
    ns = m.null_space_component(X)
    assert bool(torch.isfinite(ns).all())
    assert float(tc.nnce(u_ns, ns, U)) < 1e-3


# --------------------------------------------------------------------------- magnitudes, float32
def test_scale_invariance_mm():
    """X and U in mm (x 1000) instead of m: the same rank and test NPPE (tolerance: within a
    factor 2 or 1e-6 absolute; measured equal to 8 digits), and the same projections
    (atol 1e-6). Also X alone and U alone. u_ns: the same to within the estimate's own error
    (near-tied basis candidates of the closed form can swap with the rounding of the scale)."""
    tr = toy.generate("limit_cycle", 150, seed=1)[0]
    te = toy.generate("limit_cycle", 200, seed=2, theta=tr.theta)[0]
    m = tc.learn_constraints(tr.X, tr.U)
    Nm = m.projection(te.X)
    e = float(nppe(te.N, Nm, te.pi, te.U))
    for sx, su in ((1000.0, 1000.0), (1000.0, 1.0), (1.0, 1000.0)):
        mm = tc.learn_constraints(tr.X * sx, tr.U * su)
        assert mm.rank == m.rank == 1
        Nmm = mm.projection(te.X * sx)
        e_mm = float(nppe(te.N, Nmm, te.pi, te.U))
        assert abs(e_mm - e) <= max(1e-6, e), (sx, su, e, e_mm)
        assert torch.allclose(Nmm, Nm, atol=1e-6)
        ns, ns1 = mm.null_space_component(te.X * sx) / su, m.null_space_component(te.X)
        err = float((ns1 - te.u_ns).abs().max())
        assert float((ns - ns1).abs().max()) <= max(1e-5, 2 * err)


def test_float32_accuracy():
    """float32: the same rank as float64 and test NPPE at most 1e-3 above float64's.

    Measured (toy, 150 training / 200 test points, linear and limit-cycle policies, seeds
    0-9): the same rank in all 60 runs; NPPE excess over float64 at most 7.7e-6 at unit scale,
    2.1e-4 with X and U in mm (x 1000) and 3.1e-3 at x 1e8 (float32 round-off makes the fit
    depend on the scale). This test: limit cycle seeds 1 and 2 (the worst at unit scale and
    in mm), unit scale and mm."""
    for seed in (1, 2):
        tr = toy.generate("limit_cycle", 150, seed=seed)[0]
        te = toy.generate("limit_cycle", 200, seed=100 + seed, theta=tr.theta)[0]
        m64 = tc.learn_constraints(tr.X, tr.U)
        e64 = float(nppe(te.N, m64.projection(te.X), te.pi, te.U))
        for s in (1.0, 1000.0):
            m32 = tc.learn_constraints((tr.X * s).float(), (tr.U * s).float(), dtype=torch.float32)
            assert m32.dtype == torch.float32 and m32.rank == m64.rank == 1
            N32 = m32.projection(te.X * s)
            assert N32.dtype == torch.float32 and bool(torch.isfinite(N32).all())
            e32 = float(nppe(te.N, N32.double(), te.pi, te.U))
            assert e32 <= e64 + 1e-3, (seed, s, e32, e64)


# Once known failures (strict xfails until fixed): lengths are measured in a power-of-two unit
# where squares would under- or overflow (basis.length_unit), the float32 ridge is above eps.
# (Far points' overflow-free softmax logits: test_model.py; L-BFGS's best finite iterate:
# solvers/test_lbfgs.py.)


def test_power_of_two_rescale_is_exact():
    """X and U scaled by powers of two far outside [2^-40, 2^40]: the very same model
    (bitwise), since only exact power-of-two rescaling is used."""
    tr = toy.generate("limit_cycle", 80, seed=3)[0]
    ref = tc.learn_constraints(tr.X, tr.U, ns_basis=9, constraint_basis=9, **FAST)
    for sx, su in ((2.0**-600, 1.0), (2.0**300, 2.0**-900), (1.0, 2.0**450)):
        m = tc.learn_constraints(tr.X * sx, tr.U * su, ns_basis=9, constraint_basis=9, **FAST)
        assert m.rank == ref.rank
        assert torch.equal(m.projection(tr.X * sx), ref.projection(tr.X))
        assert torch.equal(m.null_space_component(tr.X * sx), ref.null_space_component(tr.X) * su)


def test_tiny_x_float32():
    tr = toy.generate("limit_cycle", 60, seed=1)[0]
    m = tc.learn_constraints(tr.X * 1e-30, tr.U, dtype=torch.float32, ns_basis=4, constraint_basis=4, **FAST)
    assert bool(torch.isfinite(m.projection(tr.X * 1e-30)).all())


def test_tiny_x_float64():
    tr = toy.generate("limit_cycle", 150, seed=1)[0]
    te = toy.generate("limit_cycle", 200, seed=2, theta=tr.theta)[0]
    m = tc.learn_constraints(tr.X * 1e-170, tr.U)
    assert m.rank == 1
    assert float(nppe(te.N, m.projection(te.X * 1e-170), te.pi, te.U)) < 1e-6


def test_tiny_u():
    tr = toy.generate("linear", 100, seed=1)[0]
    m = tc.learn_constraints(tr.X, tr.U * 1e-200)
    ref = tc.learn_constraints(tr.X, tr.U)
    assert m.rank == 1
    assert torch.allclose(m.projection(tr.X), ref.projection(tr.X), rtol=0, atol=1e-9)


@pytest.mark.parametrize("form", ["constant", "duplicates"])
def test_float32_fewer_distinct_states_than_rbfs(form):
    g = np.random.default_rng(0)
    X = (
        np.tile(g.uniform(-1, 1, (1, 2)), (30, 1))
        if form == "constant"
        else g.uniform(-1, 1, (3, 2))[np.arange(30) % 3]
    )
    U = g.normal(size=(30, 2))
    m = tc.learn_constraints(X, U, ns_basis=4, constraint_basis=2, centres="kmeans", dtype=torch.float32)
    assert bool(torch.isfinite(m.null_space_component(X)).all())
