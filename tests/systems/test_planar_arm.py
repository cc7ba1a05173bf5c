"""Tests of the planar three-link arm data generator (paper Sec. IV-B)."""

import math

import pytest
import torch

from torch_constraints.systems.planar_arm import (
    DEFAULT_URDF,
    SELECTIONS,
    PlanarArm,
    selection_rows,
    true_constraint,
    true_projection,
)

SEL_IDX = {"xz": [0, 1], "xpsi": [0, 2], "zpsi": [1, 2], "x": [0]}  # "x": beyond the paper


@pytest.fixture(scope="module")
def arm() -> PlanarArm:
    return PlanarArm()


@pytest.fixture(scope="module", params=list(SELECTIONS))
def data(request, arm):
    return arm.generate(request.param, n_traj=50, n_steps=50, seed=123)


def test_selections_are_the_papers():
    assert DEFAULT_URDF.is_file()
    eye = torch.eye(3, dtype=torch.float64)
    for name, idx in SEL_IDX.items():
        Lam = SELECTIONS[name]
        assert Lam.shape == (3, 3)
        assert torch.equal(Lam, torch.diag(eye[:, idx].sum(1)))  # diagonal 0/1 selector
        assert torch.equal(selection_rows(name), eye[idx])
    with pytest.raises(ValueError, match="unknown selection"):
        selection_rows("xy")


def test_shapes_and_bookkeeping(arm, data):
    M, S = 50 * 50, len(SEL_IDX[data.selection])
    assert len(data) == M
    for key, shape in [
        ("X", (M, 3)), ("U", (M, 3)), ("A", (M, S, 3)), ("N", (M, 3, 3)), ("pi", (M, 3)),
        ("u_ns", (M, 3)), ("u_ts", (M, 3)), ("b", (M, S)), ("r", (M, 3)),
        ("r_target", (50, 3)), ("q_traj", (50, 51, 3)),
    ]:  # fmt: skip
        t = getattr(data, key)
        assert t.shape == shape and t.dtype == torch.float64, key
        assert torch.isfinite(t).all(), key
    assert data.traj.shape == data.step.shape == (M,)
    assert torch.equal(data.traj, torch.arange(50).repeat_interleave(50))
    assert data.gain == arm.gain == 1.0 and data.dt == arm.dt == 0.05
    # Points are the trajectories' states, and states follow Euler steps of U.
    Q = data.q_traj
    assert torch.equal(data.X.reshape(50, 50, 3), Q[:, :-1])
    assert torch.allclose(Q[:, 1:], Q[:, :-1] + data.dt * data.U.reshape(50, 50, 3), atol=1e-15)


def test_sampling_ranges(data):
    q0 = torch.rad2deg(data.q_traj[:, 0])
    assert ((q0 >= torch.tensor([0.0, 90, 0])) & (q0 <= torch.tensor([10.0, 100, 10]))).all()
    lo, hi = torch.tensor([-1.0, 0, 0]), torch.tensor([1.0, 2, math.pi])
    assert ((data.r_target >= lo) & (data.r_target <= hi)).all()


def test_ground_truth_decomposition(arm, data):
    A, N, U, b = data.A, data.N, data.U, data.b
    idx = SEL_IDX[data.selection]
    # A is the selected rows of the task Jacobian, as the module-level helper gives.
    assert torch.allclose(A, arm.chain.planar_jacobian(data.X)[:, idx], atol=1e-14)
    assert torch.allclose(A, true_constraint(data.X, data.selection), atol=1e-14)
    assert torch.allclose(N, true_projection(data.X, data.selection), atol=1e-12)
    # u = A^+ b + N pi, with A^+ = A^T (A A^T)^-1 computed independently of pinv.
    At = A.transpose(1, 2)
    A_pinv = At @ torch.linalg.inv(A @ At)
    u_ts = (A_pinv @ b.unsqueeze(-1)).squeeze(-1)
    pi = -data.X
    assert torch.allclose(data.pi, pi)
    eye = torch.eye(3, dtype=torch.float64)
    N_ref = eye - A_pinv @ A
    assert (N - N_ref).abs().max() < 1e-10
    assert (data.u_ts - u_ts).abs().max() < 1e-10
    assert (data.u_ns - (N_ref @ pi.unsqueeze(-1)).squeeze(-1)).abs().max() < 1e-10
    assert (U - (u_ts + data.u_ns)).abs().max() < 1e-10
    # The constraint holds exactly and the two components are orthogonal.
    assert ((A @ U.unsqueeze(-1)).squeeze(-1) - b).abs().max() < 1e-10
    assert (data.u_ts * data.u_ns).sum(1).abs().max() < 1e-10
    # b is the linear attractor in the controlled coordinates.
    r_star = data.r_target[data.traj][:, idx]
    assert torch.allclose(b, data.gain * (r_star - data.r[:, idx]), atol=1e-14)


def test_projector_properties(data):
    N = data.N
    assert (N - N.transpose(1, 2)).abs().max() < 1e-12  # symmetric
    assert (N @ N - N).abs().max() < 1e-12  # idempotent
    ev = torch.linalg.eigvalsh(N)  # rank 1: eigenvalues (0, 0, 1)
    S = len(SEL_IDX[data.selection])  # eigenvalues: 0 on the row space, 1 on the null space
    want = torch.tensor([0.0] * S + [1.0] * (3 - S), dtype=torch.float64)
    assert torch.allclose(ev, want.expand_as(ev), atol=1e-10)
    assert (data.A @ N).abs().max() < 1e-12  # N projects onto the null space of A


def test_trajectories_approach_targets(arm, data):
    idx = SEL_IDX[data.selection]
    r = arm.chain.planar_pose(data.q_traj.reshape(-1, 3)).reshape(50, 51, 3)[..., idx]
    err = (r - data.r_target[:, None, idx]).norm(dim=-1)  # (n_traj, n_steps + 1)
    # A u = b gives err_{t+1} ~ (1 - gain dt) err_t = 0.95 err_t: after 50 steps ~7.7 %, plus
    # Euler's second-order error, larger with the 2-D null space of "x" (its null motion is
    # larger and curves the x coordinate).
    assert (err[:, -1] < (0.15 if data.selection == "x" else 0.1) * err[:, 0]).all()
    assert (err[:, 10] < (0.75 if data.selection == "x" else 0.65) * err[:, 0]).all()
    # The arm stays away from singularities of A on these data.
    assert torch.linalg.svdvals(data.A)[:, -1].min() > 0.05


def test_seed_reproducibility(arm):
    a = arm.generate("xz", n_traj=4, n_steps=5, seed=7)
    b = arm.generate("xz", n_traj=4, n_steps=5, seed=7)
    c = arm.generate("xz", n_traj=4, n_steps=5, seed=8)
    assert torch.equal(a.X, b.X) and torch.equal(a.U, b.U)
    assert not torch.equal(a.X, c.X)


def test_rollout_with_constraint_model(arm):
    # Passing the true constraint as a "learnt" model reproduces the true motion; the
    # paper's generalisation test uses a new target r' = (-1, 2) in (x, z).
    q0 = arm.sample_start(3, torch.Generator().manual_seed(0))
    target = torch.tensor([-1.0, 2.0, 0.0], dtype=torch.float64)
    true = arm.rollout(q0, target, "xz", n_steps=150)
    model = arm.rollout(q0, target, "xz", 150, constraint=lambda q: arm.constraint(q, "xz"))
    assert torch.allclose(true.q_traj, model.q_traj, atol=1e-14)
    tip = arm.chain.planar_pose(true.q_traj[:, -1])[:, :2]
    assert (tip - target[:2]).norm(dim=1).max() < 0.02
    # A wrong constraint (orientation task) moves the arm differently.
    wrong = arm.rollout(q0, target, "xz", 150, constraint=lambda q: arm.constraint(q, "zpsi"))
    assert (wrong.q_traj[:, -1] - true.q_traj[:, -1]).abs().max() > 0.1
