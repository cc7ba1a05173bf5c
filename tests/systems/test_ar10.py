"""Tests of the AR10 hand data generator (paper Sec. IV-C): remote-control button pressing."""

import math

import pytest
import torch

import torch_constraints as tc
from torch_constraints import control
from torch_constraints.systems.ar10 import (
    BUTTON_ROTATE,
    DEFAULT_URDF,
    JOINTS,
    LAMBDA,
    PAPER_START_DEG,
    TARGET_ROTATE,
    AR10Hand,
    paper_to_urdf,
    true_constraint,
    true_projection,
)

N_TRAJ, N_STEPS = 20, 30
NAN = math.nan


@pytest.fixture(scope="module")
def hand() -> AR10Hand:
    return AR10Hand()


@pytest.fixture(scope="module")
def data(hand):
    return hand.generate(N_TRAJ, N_STEPS, seed=123)


def test_urdf_joints_and_selection(hand):
    assert DEFAULT_URDF.is_file()
    assert hand.chain.joint_names == list(JOINTS)
    assert torch.equal(LAMBDA, torch.cat([torch.eye(3), torch.zeros(3, 3)], 1).double())
    # the URDF's limits, as tests/test_ar10_urdf.py checks them against the vendor's
    want = torch.tensor([[0.85, 2.15], [0.34, 1.5], [0.17, 1.57], [0.17, 1.57]], dtype=torch.float64)
    assert torch.allclose(hand.limits, want)


def test_shapes_and_bookkeeping(hand, data):
    M = N_TRAJ * N_STEPS
    assert len(data) == M
    for key, shape in [
        ("X", (M, 4)), ("U", (M, 4)), ("A", (M, 3, 4)), ("N", (M, 4, 4)), ("pi", (M, 4)),
        ("u_ns", (M, 4)), ("u_ts", (M, 4)), ("b", (M, 3)), ("r", (M, 6)),
        ("r_target", (N_TRAJ, 3)), ("gain", (N_TRAJ,)), ("q_traj", (N_TRAJ, N_STEPS + 1, 4)),
    ]:  # fmt: skip
        t = getattr(data, key)
        assert t.shape == shape and t.dtype == torch.float64, key
        assert torch.isfinite(t).all(), key
    assert torch.equal(data.traj, torch.arange(N_TRAJ).repeat_interleave(N_STEPS))
    assert torch.equal(data.step, torch.arange(N_STEPS).repeat(N_TRAJ))
    assert data.dt == hand.dt == 0.05
    Q = data.q_traj
    assert torch.equal(data.X.reshape(N_TRAJ, N_STEPS, 4), Q[:, :-1])
    assert torch.allclose(Q[:, 1:], Q[:, :-1] + data.dt * data.U.reshape(N_TRAJ, N_STEPS, 4), atol=1e-15)
    # r is the tips' FK at X
    assert torch.allclose(data.r, hand.chain.position(data.X), atol=1e-15)


def test_jacobian_matches_finite_differences(hand, data):
    q = data.X[::37]
    _, J = hand.task(q)
    h = 1e-6
    cols = []
    for j in range(4):
        dq = torch.zeros(4, dtype=torch.float64)
        dq[j] = h
        cols.append((hand.task(q + dq)[0] - hand.task(q - dq)[0]) / (2 * h))
    assert torch.allclose(J, torch.stack(cols, -1), atol=1e-9)


def test_constraint_has_rank_two(hand, data):
    A = data.A
    assert torch.allclose(A, hand.task(data.X)[1][:, :3], atol=0)
    assert torch.allclose(A, true_constraint(data.X), atol=1e-15)
    # Only the thumb joints move the thumb tip: the middle-finger columns vanish, numerically too.
    assert A[..., 2:].abs().max() == 0
    s = torch.linalg.svdvals(A)
    assert (s[:, 1] > 0.02).all()  # tests/test_ar10_urdf.py: sigma_min of the thumb > 0.02 m/rad
    assert (s[:, 2] <= 1e-12 * s[:, 0]).all()
    assert (torch.linalg.matrix_rank(A, rtol=1e-10) == 2).all()


def test_projection_symmetric_idempotent_rank_two(data):
    N = data.N
    assert torch.allclose(N, N.transpose(1, 2), atol=1e-14)
    assert torch.allclose(N @ N, N, atol=1e-14)
    assert torch.allclose(data.A @ N, torch.zeros_like(data.A), atol=1e-15)
    assert torch.allclose(
        torch.linalg.eigvalsh(N), torch.tensor([0.0, 0, 1, 1], dtype=torch.float64), atol=1e-12
    )
    # the projector onto the null space of A's 2-D row space (the thumb joints): diag(0, 0, 1, 1)
    assert torch.allclose(N, torch.diag(torch.tensor([0.0, 0, 1, 1], dtype=torch.float64)), atol=1e-13)
    assert torch.allclose(N, true_projection(data.X), atol=1e-15)


def test_ground_truth_decomposition(hand, data):
    # u = A^+ b + N pi, with A^+ from the 3x2 thumb block (full column rank) instead of pinv.
    Jt = data.A[..., :2]
    Jt_pinv = torch.linalg.solve(Jt.transpose(1, 2) @ Jt, Jt.transpose(1, 2))
    u_ts = torch.cat([(Jt_pinv @ data.b[..., None])[..., 0], torch.zeros(len(data), 2).double()], 1)
    assert torch.allclose(data.u_ts, u_ts, atol=1e-12)
    pi = -(data.X - hand.q_comfort)
    assert torch.allclose(data.pi, pi, atol=1e-15)
    assert torch.allclose(data.u_ns, (data.N @ pi[..., None])[..., 0], atol=1e-15)
    assert torch.allclose(data.U, u_ts + data.u_ns, atol=1e-12)
    # the task policy: b = gain (r* - r_thumb), gain per trajectory
    g = data.gain.repeat_interleave(N_STEPS)[:, None]
    assert torch.allclose(
        data.b, g * (data.r_target.repeat_interleave(N_STEPS, 0) - data.r[:, :3]), atol=1e-15
    )
    lo, hi = hand.gain_range
    assert ((data.gain >= lo) & (data.gain <= hi)).all() and data.gain.std() > 0.1
    # u_ns is the middle finger's motion only; u_ts moves the thumb only
    assert data.u_ns[:, :2].abs().max() < 1e-14 and data.u_ts[:, 2:].abs().max() < 1e-14


def test_thumb_tip_approaches_target(hand, data):
    tip = hand.chain.position(data.q_traj.reshape(-1, 4))[:, :3].reshape(N_TRAJ, N_STEPS + 1, 3)
    dist = (tip - data.r_target[:, None]).norm(dim=-1)
    assert (dist[:, 1:] < dist[:, :-1]).all()  # strictly closer at every step
    # A u = b: the distance shrinks by about (1 - gain dt) per step (first order in dt)
    want = (1 - data.gain * data.dt) ** N_STEPS
    ratio = dist[:, -1] / dist[:, 0]
    assert (ratio < 1.2 * want).all() and (ratio > 0.8 * want).all(), ratio / want
    # ... and the middle finger towards its comfort posture, at the rate of L = I
    err = (data.q_traj[..., 2:] - hand.q_comfort[2:]).norm(dim=-1)
    assert torch.allclose(err[:, -1], err[:, 0] * (1 - data.dt) ** N_STEPS, rtol=1e-10)


def test_seeds_reproducible(hand, data):
    again = hand.generate(N_TRAJ, N_STEPS, seed=123)
    for key in ("X", "U", "r_target", "gain"):
        assert torch.equal(getattr(again, key), getattr(data, key)), key
    other = hand.generate(N_TRAJ, N_STEPS, seed=124)
    assert not torch.allclose(other.X[0], data.X[0])
    # the batched generator gives each seed's data set
    many = hand.generate_many([124, 123], N_TRAJ, N_STEPS)
    for key in ("X", "U", "N", "u_ns", "r_target", "gain", "q_traj", "traj"):
        assert torch.allclose(getattr(many[1], key).double(), getattr(data, key).double(), atol=1e-12), key
        assert torch.allclose(getattr(many[0], key).double(), getattr(other, key).double(), atol=1e-12), key


def test_start_states_inside_urdf_limits(hand, data):
    lim = hand.limits
    paper = torch.tensor(PAPER_START_DEG, dtype=torch.float64)
    # the paper's intervals map onto the URDF limits, end to end
    assert torch.allclose(paper_to_urdf(paper[:, 0], lim), lim[:, 0])
    assert torch.allclose(paper_to_urdf(paper[:, 1], lim), lim[:, 1])
    q0 = hand.sample_start(2000, torch.Generator().manual_seed(0))
    assert ((q0 >= lim[:, 0]) & (q0 <= lim[:, 1])).all()
    # uniform over the whole range: every quarter of every joint's range is visited
    t = (q0 - lim[:, 0]) / (lim[:, 1] - lim[:, 0])
    for j in range(4):
        counts = torch.histc(t[:, j], bins=4, min=0, max=1)
        assert (counts > 400).all(), (j, counts)
    # the trajectories stay within the limits too (they are not enforced)
    assert ((data.q_traj >= lim[:, 0]) & (data.q_traj <= lim[:, 1])).all()


def test_remote_buttons_and_comfort_posture(hand, data):
    remote = hand.remote
    buttons = torch.stack([remote.buttons["down"], remote.buttons["up"]])
    assert remote.contains(buttons).all()
    assert 0.02 < (buttons[0] - buttons[1]).norm() < 0.04  # distinct buttons, 29 mm apart
    # both are thumb-tip positions inside the thumb's joint limits
    q_t, p = hand.thumb_on_face(torch.tensor(list(BUTTON_ROTATE.values())))
    assert torch.allclose(p, buttons, atol=1e-12)
    assert ((q_t >= hand.limits[:2, 0]) & (q_t <= hand.limits[:2, 1])).all()
    # training targets: on the face, on the "down" side of the keypad
    assert remote.contains(data.r_target).all()
    ends = hand.thumb_on_face(torch.tensor(TARGET_ROTATE))[1]
    assert remote.contains(ends).all()  # the whole target range lies on the remote
    lo, hi = ends[:, 0]
    assert ((data.r_target[:, 0] >= lo - 1e-12) & (data.r_target[:, 0] <= hi + 1e-12)).all()
    assert remote.buttons["up"][0] > hi + 0.01
    # comfort posture: inside the limits, middle tip resting on the face
    qc = hand.q_comfort
    assert ((qc >= hand.limits[:, 0]) & (qc <= hand.limits[:, 1])).all()
    assert remote.contains(hand.chain.position(qc)[:, 3:]).all()
    with pytest.raises(ValueError, match="cannot reach"):
        hand.thumb_on_face(torch.tensor([0.85]))  # the thumb tip stays below the face there


def test_true_rollout_presses_the_other_button(hand, data):
    up = hand.remote.buttons["up"]
    target = torch.cat([up, torch.full((3,), NAN, dtype=torch.float64)])  # middle tip: free
    gain, n = 2.0, 100
    q0 = data.q_traj[:, 0]
    pol = control.projected_policy(hand.projection, hand.task, target, gain, hand.null_space_policy)
    traj = control.rollout(q0, pol, n, hand.dt)
    tip = hand.chain.position(traj[:, -1])
    assert (tip[:, :3] - up).norm(dim=-1).max() < 2e-4
    assert (traj[:, -1, 2:] - hand.q_comfort[2:]).norm(dim=-1).max() < 0.01
    # Form (b) with the true N and the 6-row Jacobian is the ground-truth law A^+ b + N pi.
    ref = hand.rollout(q0, up, gain, n)
    assert torch.allclose(traj, ref.q_traj, atol=1e-10)
    # ... and so is the 3-row thumb Jacobian (J = A: (I - N) A^+ = A^+)
    pol3 = control.projected_policy(
        hand.projection, hand.thumb_task, up, gain, hand.null_space_policy, rtol=1e-10
    )
    assert torch.allclose(control.rollout(q0, pol3, n, hand.dt), ref.q_traj, atol=1e-10)


def test_tiny_learning_run(hand):
    # Rows only, from the true u_ns (step 1 is too slow for a unit test): rank 2, N~ = N.
    d = hand.generate(10, 20, seed=5)
    model = tc.learn_constraints(
        d.X, d.U, null_space_component=d.u_ns, constraint_basis=1, groups=d.traj, row_model="constant"
    )
    assert model.rank == 2
    assert torch.allclose(model.projection(d.X[:5]), d.N[:5], atol=1e-6)
