"""``refine="eq10"``: eq. (10) minimised jointly over u_ns and a constant A (closed form), with
the RBF width and placement chosen by leave-one-out eq. (10)."""

import math

import pytest
import torch

import torch_constraints as tc
from torch_constraints.learn.predict import loo_residuals
from torch_constraints.systems import toy

DT = torch.float64


def _refit_residuals(beta, U, leave, ridge=0.0):
    """Brute force: residual at the points of each mask in ``leave`` of the least-squares fit
    (ridge: ``ridge * tr(beta^T beta) / M`` of all points) on the other points."""
    R = torch.empty_like(U)
    M = beta.shape[-1]
    for out in leave:
        for b in range(U.shape[0]):
            lam = ridge * float(beta[b].square().sum()) / M
            Bk, Uk = beta[b, ~out], U[b, ~out]
            W = torch.linalg.solve(Bk.T @ Bk + lam * torch.eye(M, dtype=DT), Bk.T @ Uk)
            R[b, out] = U[b, out] - beta[b, out] @ W
    return R


@pytest.mark.parametrize("ridge", [0.0, 1e-3])
@pytest.mark.parametrize("M", [4, 2])
@pytest.mark.parametrize("grouped", [False, True])
def test_leave_out_residuals_equal_refits(grouped, M, ridge):
    """Leave-one-out and leave-one-group-out residuals equal refits without the points, for
    least squares and ridge regression, by the group's ``n x n`` block (groups of at most
    ``M`` points) and by the ``M x M`` form (``M = 2``: groups larger than the basis)."""
    g = torch.Generator().manual_seed(3)
    beta = torch.rand(2, 14, M, generator=g, dtype=DT)
    U = torch.randn(2, 14, 3, generator=g, dtype=DT)
    groups = torch.tensor([0, 0, 1, 1, 1, 2, 3, 3, 4, 5, 5, 5, 6, 6]) if grouped else None
    labels = groups if grouped else torch.arange(14)
    leave = [labels == v for v in labels.unique()]
    got = loo_residuals(beta, U, groups, ridge)
    assert torch.allclose(got, _refit_residuals(beta, U, leave, ridge), atol=1e-10)
    if ridge:  # the ridge changes the residuals (a test that could not fail otherwise)
        assert not torch.allclose(got, loo_residuals(beta, U, groups), atol=1e-6)


def test_ridge_weights_are_the_ridge_solution_per_problem():
    """``ridge_weights``: least squares where a problem's ridge is 0, the ridge solution
    elsewhere, each problem as if alone (to rounding: LAPACK's QR of a matrix depends on its
    alignment in the batch)."""
    from torch_constraints.learn.refine import ridge_weights

    g = torch.Generator().manual_seed(4)
    beta = torch.rand(3, 20, 5, generator=g, dtype=DT)
    Y = torch.randn(3, 20, 2, generator=g, dtype=DT)
    ridge = torch.tensor([0.0, 1e-2, 1e-2], dtype=DT)
    W = ridge_weights(beta, Y, ridge)
    for b in range(3):
        lam = float(ridge[b]) * float(beta[b].square().sum()) / 5
        want = torch.linalg.solve(beta[b].T @ beta[b] + lam * torch.eye(5, dtype=DT), beta[b].T @ Y[b])
        assert torch.allclose(W[b], want, atol=1e-10)
        alone = ridge_weights(beta[b : b + 1], Y[b : b + 1], ridge[b : b + 1])[0]
        assert torch.allclose(alone, W[b], rtol=1e-12, atol=1e-13)


@pytest.fixture(scope="module")
def sinusoid():
    train = toy.generate("sinusoidal", 150, trials=6, seed=2)
    test = toy.generate("sinusoidal", 150, trials=6, seed=1002, theta=train.theta)
    plain = tc.learn_constraints(train.X, train.U, method="paper")
    refined = tc.learn_constraints(train.X, train.U, refine="eq10", method="paper")
    return train, test, plain, refined


def test_refined_model_is_a_consistent_constant_constraint(sinusoid):
    train, test, _, model = sinusoid
    assert bool(model.train_info.refined[model.ranks == 1].all())
    Nm = model.projection(test.X)
    assert torch.allclose(Nm, Nm[:, :1].expand_as(Nm), atol=1e-12)  # constant
    assert torch.allclose(Nm @ Nm, Nm, atol=1e-10) and torch.allclose(Nm, Nm.transpose(-1, -2))
    # u_ns is the fit of N u: it lies in the null space everywhere, not only on the data
    A = model.constraint(test.X)
    assert (A @ model.null_space_component(test.X)[..., None]).abs().max() < 1e-10


def test_refined_constraint_is_the_joint_eq10_minimum(sinusoid):
    """No other constant row gives a lower eq. (10) jointly minimised over u_ns in the chosen
    span (a sweep over the angle of the row), and the refined u_ns is that minimiser's."""
    train, _, _, model = sinusoid
    X, U = train.X, train.U
    beta = model.null_space_model.basis(X)
    Ub = torch.linalg.svd(beta, full_matrices=False)[0]

    def joint(Nm):  # min over W of sum ||N u - beta W||^2
        NU = U @ Nm
        return (NU - Ub @ (Ub.transpose(1, 2) @ NU)).square().sum((-1, -2))

    Nm = model.projection(X[:, :1])[:, 0]
    best = joint(Nm)
    phi = torch.linspace(0, math.pi, 721, dtype=DT)
    for p in phi:
        n = torch.stack([torch.cos(p), torch.sin(p)])
        assert bool((joint((n[:, None] * n[None]).expand_as(Nm)) >= best * (1 - 1e-9)).all())
    fit = U @ Nm
    fit = Ub @ (Ub.transpose(1, 2) @ fit)
    assert torch.allclose(model.null_space_component(X), fit, atol=1e-9)


def test_refine_lowers_the_sinusoidal_error(sinusoid):
    """Table I's hardest policy at M = 16 (6 trials): the refit's median NPPE is below the
    issue's 0.5 ×10⁻² and well below Algorithm 2's with eq. (6)'s u_ns."""
    _, test, plain, refined = sinusoid
    e = [tc.nppe(test.N, m.projection(test.X), test.pi, test.U).median() for m in (plain, refined)]
    assert e[1] < 0.005 and e[1] < 0.5 * e[0]


def test_refine_leaves_other_models_alone():
    """State-dependent rows, Algorithm 1 and a given u_ns are not refitted: the same models
    to the bit as without ``refine``."""
    sd = toy.generate("linear", 200, trials=2, seed=21, constraint="state_dependent")
    lin = toy.generate("linear", 150, trials=2, seed=4)
    eye = lambda X: torch.eye(2, dtype=X.dtype).expand(*X.shape[:-1], 2, 2)  # noqa: E731
    cases = [
        (sd, dict(constraint_basis=16, row_model="rbf")),
        (lin, dict(features=eye)),
        (lin, dict(null_space_component=lin.u_ns)),
    ]
    for d, kw in cases:
        a = tc.learn_constraints(d.X, d.U, method="paper", **kw)
        b = tc.learn_constraints(d.X, d.U, refine="eq10", method="paper", **kw)
        assert not bool(b.train_info.refined.any())
        assert torch.equal(a.projection(d.X), b.projection(d.X))


def test_refine_split_over_threads_equals_one_solve(sinusoid):
    train = sinusoid[0]
    one = tc.learn_constraints(train.X[:4], train.U[:4], refine="eq10", method="paper", workers=1)
    two = tc.learn_constraints(train.X[:4], train.U[:4], refine="eq10", method="paper", workers=2)
    assert torch.equal(one.projection(train.X[:4]), two.projection(train.X[:4]))
    assert torch.equal(one.null_space_component(train.X[:4]), two.null_space_component(train.X[:4]))
    assert torch.equal(one.train_info.refined, two.train_info.refined)


def test_refined_model_round_trips(sinusoid, tmp_path):
    train, test, _, model = sinusoid
    model[0].save(tmp_path / "m.pt")
    back = tc.load(tmp_path / "m.pt")
    assert back.config["refine"] == "eq10"
    assert torch.equal(back.projection(test.X[0]), model[0].projection(test.X[0]))
    assert torch.equal(back.null_space_component(test.X[0]), model[0].null_space_component(test.X[0]))


def test_bad_refine_names_the_argument():
    d = toy.generate("linear", 40, seed=1)[0]
    with pytest.raises(ValueError, match="refine"):
        tc.learn_constraints(d.X, d.U, refine="joint")


def test_refine_with_groups_and_float32(sinusoid):
    """Leave-one-group-out selection and float32 give the same kind of model: refitted,
    constant, and about as accurate as the float64, point-wise selection."""
    train, test, _, ref = sinusoid
    X, U = train.X[:3], train.U[:3]
    groups = torch.arange(150) // 10
    e_ref = tc.nppe(test.N[:3], ref.projection(test.X)[:3], test.pi[:3], test.U[:3])
    for kw in (dict(groups=groups), dict(dtype=torch.float32)):
        m = tc.learn_constraints(X, U, refine="eq10", method="paper", **kw)
        assert bool(m.train_info.refined[m.ranks == 1].all())
        Xt = test.X[:3].to(kw.get("dtype", DT))
        e = tc.nppe(test.N[:3], m.projection(Xt).double(), test.pi[:3], test.U[:3])
        assert bool((e < 3 * e_ref + 1e-4).all()), (kw, e, e_ref)
