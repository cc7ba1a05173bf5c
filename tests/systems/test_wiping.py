"""The KUKA iiwa wiping a tilted surface (torch_constraints.systems.wiping, issue 23): the data
satisfy eq. (1)-(3) with rank A = 3, the surface rows are W J(q), the task keeps the tool on the
plane and the null-space policy wipes a circle in it."""

from __future__ import annotations

import math

import pytest
import torch

pytest.importorskip("pybullet_data", reason='the KUKA description needs pybullet: pip install -e ".[robots]"')

from torch_constraints.systems.wiping import Plane, WipingArm  # noqa: E402


@pytest.fixture(scope="module")
def arm():
    return WipingArm()


@pytest.fixture(scope="module")
def data(arm):
    return arm.generate(n_demos=4, n_steps=30, seed=3)


def test_observations_follow_eq_1_to_3(data):
    """u = A⁺b + Nπ, N = I − A⁺A a symmetric idempotent of rank 4 (A has rank 3), u_ts in the
    row space, u_ns in the null space."""
    torch.testing.assert_close(data.U, data.u_ts + data.u_ns, rtol=0, atol=1e-14)
    assert bool((torch.linalg.matrix_rank(data.A) == 3).all())
    N = data.N
    torch.testing.assert_close(N, N.transpose(1, 2), rtol=0, atol=1e-12)
    torch.testing.assert_close(N @ N, N, rtol=0, atol=1e-10)
    assert torch.allclose(
        torch.diagonal(N, dim1=1, dim2=2).sum(-1), torch.full((len(N),), 4.0, dtype=N.dtype)
    )
    torch.testing.assert_close(
        (data.A @ data.u_ns[..., None])[..., 0], torch.zeros_like(data.b), rtol=0, atol=1e-10
    )
    torch.testing.assert_close((data.A @ data.U[..., None])[..., 0], data.b, rtol=0, atol=1e-10)
    torch.testing.assert_close((N @ data.pi[..., None])[..., 0], data.u_ns, rtol=0, atol=1e-12)


def test_rows_are_the_surface_rows_of_the_jacobian(arm, data):
    """A(q) = W J(q): the tool's velocity along n and its rotation about e1, e2."""
    plane = data.planes[0]
    q = data.X[:5]
    J = arm.tool(q)[2]
    torch.testing.assert_close(data.A[:5, 0], plane.normal @ J[:, :3], rtol=0, atol=1e-14)
    torch.testing.assert_close(data.A[:5, 1], plane.e1 @ J[:, 3:], rtol=0, atol=1e-14)
    torch.testing.assert_close(data.A[:5, 2], plane.e2 @ J[:, 3:], rtol=0, atol=1e-14)
    frame = torch.stack([plane.e1, plane.e2, plane.normal])
    torch.testing.assert_close(frame @ frame.T, torch.eye(3, dtype=frame.dtype), rtol=0, atol=1e-14)
    tilt = math.degrees(math.acos(float(plane.normal[2])))
    assert tilt <= 30 * math.sqrt(2) + 1e-9  # roll and pitch within ±30°


def test_the_task_keeps_the_tool_on_the_plane_and_pi_wipes(arm, data):
    plane = data.planes[0]
    height = ((data.tool - plane.point) * plane.normal).sum(-1)
    first, last = height[data.step == 0], height[data.step == data.step.max()]
    standoff = data.standoff
    assert float((last - standoff).abs().max()) < 0.5 * float((first - standoff).abs().max())
    # the wiping circle: the in-plane distance to its centre approaches the radius
    d = data.tool - plane.centre
    d = d - (d * plane.normal).sum(-1, keepdim=True) * plane.normal
    rho_end = d[data.step == data.step.max()].norm(dim=-1)
    assert float((rho_end - plane.radius).abs().max()) < 0.03
    # the tool moves along the surface, far more than across it
    v = torch.diff(data.tool.view(4, -1, 3), dim=1)
    across = (v * plane.normal).sum(-1).abs().mean()
    assert float(v.norm(dim=-1).mean()) > 3 * float(across)


def test_home_pose_is_on_the_plane_pointing_into_it(arm):
    plane = Plane.tilted(0.3, -0.4, (0.55, 0.05, 0.35))
    q = arm.home(plane)
    p, z, _ = arm.tool(q[None])
    assert float((p[0] - plane.point).norm()) < 1e-6
    assert float(torch.dot(z[0], -plane.normal)) > 1 - 1e-9


def test_one_plane_per_demonstration(arm):
    d = arm.generate(n_demos=3, n_steps=5, seed=1, per_demo_planes=True)
    normals = torch.stack([p.normal for p in d.planes])
    assert len({tuple(n.tolist()) for n in normals}) == 3
    for k, plane in enumerate(d.planes):
        A = d.A[d.traj == k]
        torch.testing.assert_close(
            A[:, 0], plane.normal @ arm.tool(d.X[d.traj == k])[2][:, :3], rtol=0, atol=1e-14
        )


def test_the_replay_task_reproduces_the_demonstrations_under_the_true_constraint(arm, data):
    """task_fn with target 0: form (a) with Lam = W and form (b) with the true N both give
    A⁺b + Nπ, the observed u (gain and stand-off of the demonstration)."""
    from torch_constraints import control

    plane = data.planes[0]
    home = arm.home(plane)
    zero = torch.zeros(6, dtype=torch.float64)
    W = plane.weights()

    def N_true(q):
        A = W @ arm.tool(q)[2]
        return torch.eye(7, dtype=q.dtype) - torch.linalg.pinv(A) @ A

    for k in range(2):
        task = arm.task_fn(plane, float(data.standoff[k]))
        pi = arm.null_policy_fn(plane, home)
        gain = float(data.gain[k])
        X, U = data.X[data.traj == k], data.U[data.traj == k]
        fa = control.selection_policy(W, task, zero, gain, pi)
        fb = control.projected_policy(N_true, task, zero, gain, pi)
        torch.testing.assert_close(fa(X), U, rtol=0, atol=1e-12)
        torch.testing.assert_close(fb(X), U, rtol=0, atol=1e-12)


def test_a_moved_plane_keeps_its_constraint_rows():
    plane = Plane.tilted(0.2, 0.1, (0.5, 0.0, 0.3))
    moved = plane.moved(0.015, (0.01, -0.02), 0.07)
    torch.testing.assert_close(moved.weights(), plane.weights(), rtol=0, atol=0)
    torch.testing.assert_close(moved.point - plane.point, 0.015 * plane.normal, rtol=0, atol=1e-15)
    in_plane = moved.centre - moved.point
    assert abs(float(in_plane @ plane.normal)) < 1e-15
    assert moved.radius == 0.07


def test_surface_normal_of_rows_that_span_the_true_ones(arm, data):
    """The normal is read off any basis of W's row space, and off A J⁺ (Algorithm 2's rows)."""
    from torch_constraints.systems.wiping import surface_normal

    plane = data.planes[0]
    W = plane.weights()
    Rot = torch.linalg.qr(torch.randn(3, 3, generator=torch.Generator().manual_seed(0), dtype=W.dtype))[0]
    J = arm.tool(data.X[:4])[2]
    A = (Rot @ W) @ J  # rotated rows in joint space
    for Lam in (W, Rot @ W, A @ torch.linalg.pinv(J)):
        n = surface_normal(Lam)
        assert float(torch.abs(n @ plane.normal).min()) > 1 - 1e-12
    # one row with an angular part: its linear part
    row = torch.cat([plane.e1, plane.e2])[None]
    torch.testing.assert_close(surface_normal(row).abs(), plane.e1.abs(), rtol=0, atol=1e-14)


def test_a_small_fit_given_the_true_u_ns_recovers_rank_3_and_the_normal(arm, data):
    """Algorithm 1 on 4 demonstrations with the true u_ns handed in (step 1 is what the wiping
    data do not decide, issue 23): rank 3 and the surface normal; the replay then follows the
    true one."""
    import torch_constraints as tc
    from torch_constraints import control
    from torch_constraints.systems import robots
    from torch_constraints.systems.wiping import surface_normal

    features = tc.JacobianRows(robots.urdf_file("kuka_iiwa"), "lbr_iiwa_link_7")
    m = tc.learn_constraints(
        data.X, data.U, features=features, groups=data.traj, null_space_component=data.u_ns
    )
    assert m.rank == 3
    plane = data.planes[0]
    n = surface_normal(m.selection(data.X[:5]))
    assert float((n @ plane.normal).abs().min()) > 1 - 1e-9
    moved = plane.moved(0.01, (0.02, 0.0), 0.06)
    home = arm.home(moved)
    task, pi, zero = arm.task_fn(moved), arm.null_policy_fn(moved, home), torch.zeros(6, dtype=torch.float64)
    true = control.rollout(home, control.selection_policy(moved.weights(), task, zero, 2.0, pi), 10, 0.05)
    learnt = control.rollout(home, control.selection_policy(m, task, zero, 2.0, pi), 10, 0.05)
    torch.testing.assert_close(learnt, true, rtol=0, atol=1e-8)
