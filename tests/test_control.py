"""Tests of torch_constraints.control: eq. (2) actions, forms (a)/(b) and batched rollouts."""

import math

import pytest
import torch

from torch_constraints import control
from torch_constraints.systems.planar_arm import SELECTIONS, PlanarArm, selection_rows

DT = torch.float64
# The paper's new target r' = (-1, 2) of Fig. 5 (right); per task space the 2-D target is
# put in the controlled coordinates, NaN marks the free one.
NEW_TARGET = {
    "xz": (-1.0, 2.0, math.nan),
    "xpsi": (-1.0, math.nan, math.pi / 2),
    "zpsi": (math.nan, 2.0, math.pi / 2),
}


@pytest.fixture(scope="module")
def arm() -> PlanarArm:
    return PlanarArm()


def random_states(n: int, seed: int) -> torch.Tensor:
    """States with ``q2`` away from 0 and pi, where the arm's (x, z, psi) Jacobian
    (``det J = l1 l2 sin q2``) is singular."""
    g = torch.Generator().manual_seed(seed)
    q = torch.rand(n, 3, generator=g, dtype=DT) * 2 * math.pi - math.pi
    q[:, 1] = 0.3 + 2.5 * torch.rand(n, generator=g, dtype=DT)
    return q


def random_targets(n: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.tensor([-1.0, 0.0, 0.0], dtype=DT) + torch.tensor(
        [2.0, 2.0, math.pi], dtype=DT
    ) * torch.rand(n, 3, generator=g, dtype=DT)


def eq2_reference(arm, q, target, selection, gain):
    """``A^+ b' + N pi`` with ``A = Lam J``, ``b' = Lam K (r' - r)``, computed directly."""
    r, J = arm.task(q)
    Lam = selection_rows(selection)
    A = Lam @ J
    b = gain * (target - r) @ Lam.T
    A_pinv = A.transpose(1, 2) @ torch.linalg.inv(A @ A.transpose(1, 2))  # full row rank here
    N = torch.eye(3, dtype=DT) - A_pinv @ A
    pi = arm.null_space_policy(q)
    return (A_pinv @ b[..., None])[..., 0] + (N @ pi[..., None])[..., 0], N


@pytest.mark.parametrize("selection", list(SELECTIONS))
def test_form_b_with_true_projection_is_eq2(arm, selection):
    """(i) Form (b) with the exact ``N`` equals ``A^+ b' + N pi``, ``b' = Lam K (r' - r)``.

    Proof: ``I - N = A^+ A`` and ``A = Lam J``, so ``(I - N) J^+ = A^+ Lam J J^+ = A^+ Lam``
    when ``J`` is invertible (more generally ``J J^+ = I``); hence
    ``(I - N) J^+ K e + N pi = A^+ (Lam K e) + N pi``.
    Targets here are full 3-vectors: the uncontrolled coordinate's error is removed exactly.
    """
    q = random_states(64, seed=1)
    target = random_targets(64, seed=2)
    for gain in (1.0, 2.5):
        ref, _ = eq2_reference(arm, q, target, selection, gain)
        pol = control.projected_policy(
            lambda x: arm.projection(x, selection), arm.task, target, gain, arm.null_space_policy
        )
        assert pol.form == "b"
        u = pol(q)
        torch.testing.assert_close(u, ref, atol=1e-10, rtol=1e-10)
        if gain == 1.0:  # the arm's own data-generating law
            torch.testing.assert_close(u, arm.policy(q, target, selection)["u"], atol=1e-10, rtol=0)


@pytest.mark.parametrize("selection", list(SELECTIONS))
def test_form_a_with_true_selection_is_eq2(arm, selection):
    """(ii) Form (a) with the true ``Lam`` (constant, a callable, or a model-like object with
    ``.selection``) and ``Phi = J`` equals ``A^+ b' + N pi``; NaN targets mark the free
    coordinate."""
    q = random_states(64, seed=3)
    target = random_targets(64, seed=4)
    Lam = selection_rows(selection)
    ref, N_ref = eq2_reference(arm, q, target, selection, 1.7)

    class FakeAlg1:  # duck-typed single-problem model
        batched = False

        def selection(self, X):
            return Lam.expand(X.shape[0], 2, 3)

    for sel in (Lam, lambda x: Lam.expand(x.shape[0], 2, 3), FakeAlg1()):
        pol = control.selection_policy(sel, arm.task, target, 1.7, arm.null_space_policy)
        t = pol.terms(q)
        torch.testing.assert_close(t["u"], ref, atol=1e-10, rtol=1e-10)
        torch.testing.assert_close(t["N"], N_ref, atol=1e-10, rtol=1e-10)
        torch.testing.assert_close(t["u_ts"] + t["u_ns"], t["u"])
    # a NaN in the free coordinate changes nothing
    free = [i for i in range(3) if Lam[:, i].abs().sum() == 0][0]
    t_nan = target.clone()
    t_nan[:, free] = math.nan
    pol = control.selection_policy(Lam, arm.task, t_nan, 1.7, arm.null_space_policy)
    torch.testing.assert_close(pol(q), ref, atol=1e-10, rtol=1e-10)


@pytest.fixture(scope="module")
def learnt(arm):
    """Small real models of the (x, z) task (given the exact u_ns, so step 1 is skipped):
    Algorithm 1 (Phi = J) recovers Lam up to a rotation; Algorithm 2 with constant rows."""
    import torch_constraints as tc

    d = arm.generate("xz", 10, 10, seed=0)
    kw = dict(ns_basis=4, constraint_basis=1, null_space_component=d.u_ns)
    alg1 = tc.learn_constraints(d.X, d.U, features=lambda X: arm.task(X)[1], **kw)
    alg2 = tc.learn_constraints(d.X, d.U, **kw)
    return alg1, alg2


def test_learnt_model_adapters(arm, learnt):
    """LearnedConstraints plug in directly: form (a) with an Algorithm 1 model that found the
    true selection gives the true law; form (b) uses ``model.projection``; an Algorithm 2
    model has no selection (TypeError)."""
    alg1, alg2 = learnt
    assert alg1.rank == 2 and alg2.rank == 2
    q = random_states(32, seed=9)
    target = torch.tensor([-1.0, 2.0, math.nan], dtype=DT)
    ref, _ = eq2_reference(arm, q, torch.nan_to_num(target), "xz", 1.0)
    ua = control.selection_policy(alg1, arm.task, target, 1.0, arm.null_space_policy)(q)
    torch.testing.assert_close(ua, ref, atol=1e-8, rtol=1e-8)
    ub = control.projected_policy(alg1, arm.task, target, 1.0, arm.null_space_policy)(q)
    torch.testing.assert_close(ub, ref, atol=1e-8, rtol=1e-8)
    # form (b) with the Algorithm 2 model, against a direct computation
    N = alg2.projection(q)
    torch.testing.assert_close(control.as_projection_fn(alg2)(q), N)
    r, J = arm.task(q)
    e = torch.nan_to_num(target - r)
    u_p = (torch.linalg.pinv(J) @ e[..., None])[..., 0]
    pi = arm.null_space_policy(q)
    want = u_p - (N @ u_p[..., None])[..., 0] + (N @ pi[..., None])[..., 0]
    t = control.projected_policy(alg2, arm.task, target, 1.0, arm.null_space_policy).terms(q)
    torch.testing.assert_close(t["u"], want)
    torch.testing.assert_close(t["u_prime"], u_p)
    # float32 states: the model's float64 output is cast to the states' dtype
    assert control.as_projection_fn(alg2)(q.float()).dtype == torch.float32
    with pytest.raises(TypeError, match="Algorithm 1"):
        control.selection_policy(alg2, arm.task, target)(q)


def test_forms_agree_for_a_four_joint_task():
    """General shapes (Q = 4 joints, R = 3 task rows, like a thumb tip): ``J`` (3x4) has full
    row rank, ``J J^+ = I``, so ``(I - N) J^+ = A^+ Lam J J^+ = A^+ Lam`` still holds and forms
    (a) and (b) agree, for all three rows and for two of them; the null-space part is
    nonzero (rank < 4)."""
    g = torch.Generator().manual_seed(0)
    W = torch.randn(3, 4, 4, generator=g, dtype=DT)

    def task_fn(q):  # a smooth nonlinear 3-D task of 4 joints
        r = torch.stack([torch.sin(q @ W[i] @ torch.ones(4, dtype=DT)) for i in range(3)], 1) + q[:, :3]
        J = torch.func.vmap(torch.func.jacrev(lambda x: task_fn_single(x)))(q)
        return r, J

    def task_fn_single(x):
        return torch.stack([torch.sin(x @ W[i] @ torch.ones(4, dtype=DT)) for i in range(3)]) + x[:3]

    q = torch.randn(64, 4, generator=g, dtype=DT)
    target = torch.tensor([0.1, -0.2, 0.3], dtype=DT)
    pi = lambda x: -x  # noqa: E731

    def N_true(x):
        return control.null_space_projector(task_fn(x)[1])

    ua = control.selection_policy(torch.eye(3, dtype=DT), task_fn, target, 1.0, pi)(q)
    ub = control.projected_policy(N_true, task_fn, target, 1.0, pi)
    tb = ub.terms(q)
    torch.testing.assert_close(tb["u"], ua, atol=1e-9, rtol=1e-9)
    assert tb["u_ns"].norm(dim=1).min() > 0
    Lam = torch.eye(3, dtype=DT)[[0, 2]]
    ua2 = control.selection_policy(Lam, task_fn, target, 1.0, pi)(q)
    ub2 = control.projected_policy(
        lambda x: control.null_space_projector(Lam @ task_fn(x)[1]), task_fn, target, 1.0, pi
    )
    torch.testing.assert_close(ub2(q), ua2, atol=1e-9, rtol=1e-9)
    traj = control.rollout(q[:5], ub, 7, 0.05)
    assert traj.shape == (5, 8, 4)


def test_true_rollout_reaches_new_target_and_reproduces_the_generator(arm):
    """(iii) Under the true constraint, the new target r' = (-1, 2) (x, z task) is reached
    from the paper's start states; the rollout equals PlanarArm.rollout (same law)."""
    g = torch.Generator().manual_seed(5)
    q0 = arm.sample_start(8, g)
    for selection, target in NEW_TARGET.items():
        target = torch.tensor(target, dtype=DT)
        Lam = selection_rows(selection)
        pol = control.selection_policy(Lam, arm.task, target, arm.gain, arm.null_space_policy)
        traj = control.rollout(q0, pol, 100, arm.dt)
        assert traj.shape == (8, 101, 3)
        idx = [i for i in range(3) if Lam[:, i].abs().sum() > 0]
        r = arm.task(traj.reshape(-1, 3))[0].reshape(8, 101, 3)[..., idx]
        err = (r - target[idx]).norm(dim=-1)
        # A u = b: the error shrinks by (1 - gain dt) per Euler step (0.95**100 ~ 6e-3)
        assert (err[:, -1] < 1.05 * (1 - arm.gain * arm.dt) ** 100 * err[:, 0]).all(), err[:, -1]
        assert (err[:, 1:] <= err[:, :-1] + 1e-12).all()  # monotone approach (A u = b exactly)
        ref = arm.rollout(q0, torch.nan_to_num(target), selection, 20).q_traj
        torch.testing.assert_close(traj[:, :21], ref, atol=1e-10, rtol=0)
        # form (b) with the true projection gives the same motion
        pol_b = control.projected_policy(
            lambda x, s=selection: arm.projection(x, s), arm.task, target, arm.gain, arm.null_space_policy
        )
        torch.testing.assert_close(control.rollout(q0, pol_b, 20, arm.dt), traj[:, :21], atol=1e-8, rtol=0)


def test_operational_space_action_properties():
    """(iv) ``u = A^+ b + N pi`` satisfies ``A u = b`` and ``N u = N pi``; robust and
    min-norm at rank-deficient ``A``."""
    g = torch.Generator().manual_seed(7)
    M, S, Q = 50, 2, 5
    A = torch.randn(M, S, Q, generator=g, dtype=DT)
    b = torch.randn(M, S, generator=g, dtype=DT)
    pi = torch.randn(M, Q, generator=g, dtype=DT)
    N = control.null_space_projector(A)
    u = control.operational_space_action(A, b, N, pi)
    torch.testing.assert_close((A @ u[..., None])[..., 0], b)
    torch.testing.assert_close((N @ u[..., None])[..., 0], (N @ pi[..., None])[..., 0])
    torch.testing.assert_close(control.operational_space_action(A, b, None, pi), u)  # N from A
    torch.testing.assert_close(N @ N, N)  # a projector
    u0 = control.operational_space_action(A, b)  # pi = 0: the min-norm solution, in row space
    torch.testing.assert_close((N @ u0[..., None])[..., 0], torch.zeros_like(u0), atol=1e-12, rtol=0)
    # rank deficient: two equal rows; u is finite, A u = projection of b on range(A)
    Ad = torch.cat([A[:, :1], A[:, :1]], 1)
    ud = control.operational_space_action(Ad, b, None, pi)
    assert torch.isfinite(ud).all()
    bd = b.mean(1, keepdim=True).expand(M, 2)
    torch.testing.assert_close((Ad @ ud[..., None])[..., 0], bd)
    Nd = control.null_space_projector(Ad)
    torch.testing.assert_close(Nd @ Nd, Nd)
    assert torch.allclose(
        torch.linalg.matrix_rank(torch.eye(Q, dtype=DT) - Nd), torch.ones(M, dtype=torch.long)
    )
    # rank 0 (S = 0): u = pi
    torch.testing.assert_close(control.operational_space_action(A[:, :0], b[:, :0], None, pi), pi)
    # broadcasting: one A for all b
    ub = control.operational_space_action(A[0], b)
    torch.testing.assert_close((A[0] @ ub[..., None])[..., 0], b)


def test_shapes_dtypes_and_errors(arm):
    """(v) shapes and dtypes are kept; bad shapes raise ValueError."""
    g = torch.Generator().manual_seed(8)
    A = torch.randn(4, 2, 3, generator=g)
    b = torch.randn(4, 2, generator=g)
    pi = torch.randn(4, 3, generator=g)
    u = control.operational_space_action(A, b, None, pi)
    assert u.shape == (4, 3) and u.dtype == torch.float32
    assert control.null_space_projector(A.double()).dtype == torch.float64
    for args in (
        (A[0, 0], b),  # A not a matrix
        (A, b[:, :1]),  # S mismatch
        (A, b, torch.eye(2)),  # N not Q x Q
        (A, b, None, pi[:, :2]),  # pi not Q
        (A, b[:3]),  # batch mismatch
    ):
        with pytest.raises(ValueError):
            control.operational_space_action(*args)
    with pytest.raises(TypeError):
        control.operational_space_action(A.numpy(), b)

    q = arm.sample_start(6, torch.Generator().manual_seed(0))
    target = torch.tensor([-1.0, 2.0, math.nan], dtype=DT)
    pol = control.selection_policy(selection_rows("xz"), arm.task, target, 1.0, arm.null_space_policy)
    traj = control.rollout(q, pol, 3, 0.1)
    assert traj.shape == (6, 4, 3) and traj.dtype == torch.float64
    torch.testing.assert_close(traj[:, 0], q)
    assert control.rollout(q[0], pol, 2, 0.1).shape == (1, 3, 3)  # (D,) start: one trajectory
    t = pol.terms(q)
    assert t["A"].shape == (6, 2, 3) and t["b"].shape == (6, 2) and t["N"].shape == (6, 3, 3)
    # the gain as a diagonal or a matrix
    for K in (torch.full((3,), 2.0), 2.0 * torch.eye(3)):
        u2 = control.selection_policy(selection_rows("xz"), arm.task, target, K, arm.null_space_policy)(q)
        torch.testing.assert_close(
            u2,
            control.selection_policy(selection_rows("xz"), arm.task, target, 2.0, arm.null_space_policy)(q),
        )
    # per-trajectory targets (T, R)
    tt = torch.tensor([[-1.0, 2.0, 0.0]], dtype=DT).expand(6, 3)
    torch.testing.assert_close(
        control.selection_policy(selection_rows("xz"), arm.task, tt, 1.0, arm.null_space_policy)(q), pol(q)
    )

    with pytest.raises(ValueError, match="x0"):
        control.rollout(q[None], pol, 3, 0.1)
    with pytest.raises(ValueError, match="n_steps"):
        control.rollout(q, pol, 0, 0.1)
    with pytest.raises(ValueError, match="dt"):
        control.rollout(q, pol, 3, 0.0)
    with pytest.raises(ValueError, match="velocity_fn"):
        control.rollout(q, lambda x: x[:, :2], 3, 0.1)
    with pytest.raises(ValueError, match="target"):
        control.selection_policy(selection_rows("xz"), arm.task, target[:2], 1.0)(q)  # R = 2 vs J's 3
    with pytest.raises(ValueError, match="target"):
        control.projected_policy(lambda x: arm.projection(x, "xz"), arm.task, torch.zeros(2, 2, 3), 1.0)
    with pytest.raises(ValueError, match="gain"):
        control.projected_policy(lambda x: arm.projection(x, "xz"), arm.task, target, torch.ones(2))
    with pytest.raises(ValueError, match="selection"):
        control.selection_policy(lambda x: torch.zeros(len(x), 2, 2, dtype=DT), arm.task, target)(q)
    with pytest.raises(ValueError, match="projection"):
        control.projected_policy(lambda x: torch.zeros(len(x), 2, 2, dtype=DT), arm.task, target)(q)
    with pytest.raises(ValueError, match="null_policy"):
        control.projected_policy(
            lambda x: arm.projection(x, "xz"), arm.task, target, 1.0, lambda x: x[:, :2]
        )(q)
    with pytest.raises(ValueError, match="x must"):
        pol(q[0])

    class Batched:
        batched = True

        def projection(self, X):  # pragma: no cover - never reached
            raise AssertionError

        selection = projection

    with pytest.raises(ValueError, match="model\\[b\\]"):
        control.projected_policy(Batched(), arm.task, target)
    with pytest.raises(ValueError, match="model\\[b\\]"):
        control.selection_policy(Batched(), arm.task, target)
    with pytest.raises(TypeError):
        control.selection_policy(3, arm.task, target)
