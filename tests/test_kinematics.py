"""Tests of torch_constraints.kinematics against yourdfpy, finite differences and the
closed-form kinematics of the planar three-link arm."""

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from torch_constraints.kinematics import KinematicChain, planar_task

ARM_URDF = Path(__file__).resolve().parents[1] / "urdf" / "planar_3link.urdf"
LENGTHS = (1.0, 1.0, 0.5)

# A branched 3-D robot exercising what pytorch-kinematics gets wrong or approximates:
# non-trivial float64 origins (rpy, many digits), an unnormalised revolute axis, a
# prismatic joint, a mimic joint (j2 follows j1), and a continuous joint without <axis>
# (URDF default: x). The prismatic axis is a unit vector because yourdfpy, unlike
# pytorch-kinematics, KDL and this package, does not normalise prismatic axes.
GENERIC_URDF = """<?xml version="1.0"?>
<robot name="generic">
  <link name="base"/><link name="l1"/><link name="l2"/><link name="l3"/>
  <link name="tool"/><link name="finger"/>
  <joint name="j1" type="revolute">
    <parent link="base"/><child link="l1"/>
    <origin xyz="0.1 -0.2 0.3" rpy="0.3 -0.2 0.1"/>
    <axis xyz="0.3 0.5 1.0"/>
    <limit lower="-2" upper="2.5" effort="1" velocity="1"/>
  </joint>
  <joint name="j2" type="revolute">
    <parent link="l1"/><child link="l2"/>
    <origin xyz="0.712345678 -0.2 0.31" rpy="-0.3 1.2 0.7"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3" upper="3" effort="1" velocity="1"/>
    <mimic joint="j1" multiplier="-0.7" offset="0.2"/>
  </joint>
  <joint name="j3" type="prismatic">
    <parent link="l2"/><child link="l3"/>
    <origin xyz="0.4 0.1 -0.123456789" rpy="0.5 0.4 -0.3"/>
    <axis xyz="0.4242640687119285 0.565685424949238 0.7071067811865476"/>
    <limit lower="-0.5" upper="0.5" effort="1" velocity="1"/>
  </joint>
  <joint name="tool_joint" type="fixed">
    <parent link="l3"/><child link="tool"/>
    <origin xyz="0.05 0.15 0.2" rpy="0.1 0.2 0.3"/>
  </joint>
  <joint name="j4" type="continuous">
    <parent link="l1"/><child link="finger"/>
    <origin xyz="0.3 0.3 0.1" rpy="1.0 0.0 -0.4"/>
  </joint>
</robot>
"""
GENERIC_LINKS = ["tool", "finger"]


def _yourdfpy_fk(chain: KinematicChain, q: torch.Tensor, links) -> np.ndarray:
    """(N, L, 4, 4) reference poses from yourdfpy (which applies mimic joints itself)."""
    cfg = chain.actuated_configuration(q)
    out = np.empty((len(cfg), len(links), 4, 4))
    for n, c in enumerate(cfg):
        chain.urdf.update_cfg(c)
        for i, link in enumerate(links):
            out[n, i] = chain.urdf.get_transform(link, chain.base_link)
    return out


def _rand_q(chain: KinematicChain, n: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return 2.0 * torch.rand(n, chain.n_joints, generator=g, dtype=torch.float64) - 1.0


def _fd_jacobian(pose_fn, q: torch.Tensor, h: float = 1e-6) -> torch.Tensor:
    """(N, 6L, D) central-difference geometric Jacobian of pose_fn: q (N,D) -> (N,L,4,4).

    Linear rows: dp/dq; angular rows: vee(dR/dq R^T).
    """
    N, D = q.shape
    T = pose_fn(q)
    L = T.shape[1]
    J = torch.zeros(N, L, 6, D, dtype=torch.float64)
    for k in range(D):
        e = torch.zeros(D, dtype=torch.float64)
        e[k] = h
        dT = (pose_fn(q + e) - pose_fn(q - e)) / (2 * h)
        J[:, :, :3, k] = dT[..., :3, 3]
        W = dT[..., :3, :3] @ T[..., :3, :3].transpose(-1, -2)
        J[:, :, 3:, k] = torch.stack([W[..., 2, 1], W[..., 0, 2], W[..., 1, 0]], dim=-1)
    return J.reshape(N, 6 * L, D)


@pytest.fixture(scope="module")
def arm() -> KinematicChain:
    return KinematicChain(ARM_URDF, "end_effector")


@pytest.fixture(scope="module")
def generic() -> KinematicChain:
    return KinematicChain(GENERIC_URDF, GENERIC_LINKS)


def _analytic_arm(q: torch.Tensor):
    """Closed-form (x, z, psi) and its Jacobian for the planar arm (axes -y)."""
    l1, l2, l3 = LENGTHS
    a1, a12, a123 = q[:, 0], q[:, 0] + q[:, 1], q.sum(1)
    x = l1 * torch.cos(a1) + l2 * torch.cos(a12) + l3 * torch.cos(a123)
    z = l1 * torch.sin(a1) + l2 * torch.sin(a12) + l3 * torch.sin(a123)
    s1, s12, s123 = l1 * torch.sin(a1), l2 * torch.sin(a12), l3 * torch.sin(a123)
    c1, c12, c123 = l1 * torch.cos(a1), l2 * torch.cos(a12), l3 * torch.cos(a123)
    Jx = torch.stack([-(s1 + s12 + s123), -(s12 + s123), -s123], dim=1)
    Jz = torch.stack([c1 + c12 + c123, c12 + c123, c123], dim=1)
    Jpsi = torch.ones_like(Jx)
    return torch.stack([x, z, a123], 1), torch.stack([Jx, Jz, Jpsi], 1)


# ---------------------------------------------------------------------------- basics
def test_arm_structure(arm):
    assert arm.joint_names == ["joint1", "joint2", "joint3"]
    assert arm.n_joints == 3 and arm.base_link == "base_link"
    assert arm.limits.shape == (3, 2) and arm.limits.dtype == torch.float64
    assert torch.allclose(arm.limits, torch.tensor([[-math.pi, math.pi]] * 3, dtype=torch.float64))


def test_zero_pose_is_stretched_along_x(arm):
    T = arm.forward(torch.zeros(3))["end_effector"]
    assert T.shape == (1, 4, 4)
    expected = torch.eye(4, dtype=torch.float64)
    expected[0, 3] = sum(LENGTHS)
    assert torch.allclose(T[0], expected, atol=1e-15)


def test_shapes_dtypes_and_inputs(arm, generic):
    q = _rand_q(generic, 5)
    assert generic.position(q).shape == (5, 6)
    assert generic.jacobian(q).shape == (5, 12, 3)
    assert generic.position_jacobian(q).shape == (5, 6, 3)
    assert generic.transforms(q).shape == (5, 2, 4, 4)
    assert set(generic.forward(q)) == set(GENERIC_LINKS)
    # 1-D, list and numpy inputs are accepted and batched as N = 1.
    for qi in ([0.1, 0.2, 0.3], np.array([0.1, 0.2, 0.3]), torch.tensor([0.1, 0.2, 0.3])):
        assert arm.position(qi).shape == (1, 3)
    with pytest.raises(ValueError, match="shape"):
        arm.position(torch.zeros(4, 2))
    arm32 = KinematicChain(ARM_URDF, "end_effector", dtype=torch.float32)
    q = _rand_q(arm, 4)
    assert arm32.jacobian(q).dtype == torch.float32
    assert torch.allclose(arm32.position(q).double(), arm.position(q), atol=1e-5)


# ---------------------------------------------------------------------------- FK
@pytest.mark.parametrize("which", ["arm", "generic"])
def test_fk_matches_yourdfpy(which, arm, generic):
    chain = arm if which == "arm" else generic
    q = 3.0 * _rand_q(chain, 16, seed=1)
    ref = _yourdfpy_fk(chain, q, chain.end_links)
    got = chain.transforms(q).numpy()
    # Offsets are rebuilt in float64, so agreement is at rounding level (raw
    # pytorch-kinematics would be off by ~1e-7 from its float32 offsets).
    assert np.abs(got - ref).max() < 1e-12


# ---------------------------------------------------------------------------- Jacobians
@pytest.mark.parametrize("which", ["arm", "generic"])
def test_jacobian_matches_finite_differences(which, arm, generic):
    chain = arm if which == "arm" else generic
    q = _rand_q(chain, 8, seed=2)
    J_fd = _fd_jacobian(chain.transforms, q)
    assert (chain.jacobian(q) - J_fd).abs().max() < 1e-6


def test_mimic_jacobian_chain_rule_against_yourdfpy(generic):
    # Finite differences of yourdfpy's FK, which applies q_j2 = -0.7 q_j1 + 0.2 itself.
    assert generic.joint_names == ["j1", "j3", "j4"]
    q = _rand_q(generic, 6, seed=3)

    def ref_pose(qq):
        return torch.from_numpy(_yourdfpy_fk(generic, qq, GENERIC_LINKS))

    J_fd = _fd_jacobian(ref_pose, q)
    J = generic.jacobian(q)
    assert (J - J_fd).abs().max() < 1e-6
    # The coupling q_pk = M q + c carries the URDF's multiplier and offset.
    M, c, names = generic.coupling
    assert names == ["j1", "j2", "j3", "j4"]
    assert M[1, 0] == -0.7 and c[1] == 0.2


def test_autograd_matches_jacobian(generic):
    q = _rand_q(generic, 3, seed=4)
    Jp = generic.position_jacobian(q)
    for n in range(3):
        Ja = torch.autograd.functional.jacobian(lambda x: generic.position(x)[0], q[n])
        assert torch.allclose(Ja, Jp[n], atol=1e-12)


def test_joint_subset_and_fixed_values(arm):
    sub = KinematicChain(ARM_URDF, "end_effector", joints=["joint3", "joint1"], q_fixed={"joint2": 0.4})
    assert sub.joint_names == ["joint3", "joint1"] and sub.n_joints == 2
    qs = _rand_q(sub, 5, seed=5)
    qfull = torch.stack([qs[:, 1], torch.full((5,), 0.4, dtype=torch.float64), qs[:, 0]], 1)
    assert torch.allclose(sub.position(qs), arm.position(qfull), atol=1e-14)
    assert torch.allclose(sub.jacobian(qs), arm.jacobian(qfull)[:, :, [2, 0]], atol=1e-14)
    assert torch.allclose(sub.limits, arm.limits[[2, 0]])


def test_fixed_master_drives_mimic(generic):
    # Holding the master j1 fixed still moves the mimic j2 with it.
    sub = KinematicChain(GENERIC_URDF, GENERIC_LINKS, joints=["j3", "j4"], q_fixed={"j1": 0.3})
    q = _rand_q(sub, 4, seed=6)
    qfull = torch.stack([torch.full((4,), 0.3, dtype=torch.float64), q[:, 0], q[:, 1]], 1)
    assert torch.allclose(sub.transforms(q), generic.transforms(qfull), atol=1e-14)
    assert torch.allclose(sub.jacobian(q), generic.jacobian(qfull)[:, :, 1:], atol=1e-14)


def test_multiple_end_links_stack_single_ones(generic):
    q = _rand_q(generic, 4, seed=7)
    singles = [KinematicChain(GENERIC_URDF, link) for link in GENERIC_LINKS]
    assert torch.allclose(generic.jacobian(q), torch.cat([s.jacobian(q) for s in singles], 1))
    assert torch.allclose(generic.position(q), torch.cat([s.position(q) for s in singles], 1))
    # The finger hangs off l1 only: j3 (prismatic, on the tool branch) does not move it.
    assert generic.jacobian(q)[:, 6:, 1].abs().max() == 0


def test_axes_are_normalised():
    # Scaling a joint axis must not change the kinematics (URDF axes are directions).
    scaled = GENERIC_URDF.replace(
        "0.4242640687119285 0.565685424949238 0.7071067811865476", "0.3 0.4 0.5"
    ).replace("0.3 0.5 1.0", "0.6 1.0 2.0")
    a, b = KinematicChain(GENERIC_URDF, GENERIC_LINKS), KinematicChain(scaled, GENERIC_LINKS)
    q = _rand_q(a, 4, seed=10)
    assert torch.allclose(a.transforms(q), b.transforms(q), atol=1e-14)
    assert torch.allclose(a.jacobian(q), b.jacobian(q), atol=1e-14)


def test_default_axis_is_x_and_continuous_limits(generic):
    # j4 has no <axis>: the URDF default is x (pytorch-kinematics alone would use z).
    assert torch.isinf(generic.limits[2]).all()
    T = generic.forward(torch.zeros(3))["finger"][0]
    q = torch.tensor([0.0, 0.0, 1e-3], dtype=torch.float64)
    J = generic.jacobian(q)[0, 9:12, 2]  # angular velocity of finger due to j4
    assert torch.allclose(J, T[:3, 0], atol=1e-12)


# ---------------------------------------------------------------------------- planar task
def test_planar_task_matches_closed_form(arm):
    q = 3.0 * _rand_q(arm, 32, seed=8)
    r, J = planar_task(arm, q)
    r_ref, J_ref = _analytic_arm(q)
    assert r.shape == (32, 3) and J.shape == (32, 3, 3)
    assert (r - r_ref).abs().max() < 1e-12
    assert (J - J_ref).abs().max() < 1e-12
    # psi is unwrapped (q1+q2+q3) and agrees with the FK orientation modulo 2 pi.
    R = arm.forward(q)["end_effector"][:, :3, :3]
    psi_fk = torch.atan2(R[:, 2, 0], R[:, 0, 0])
    assert torch.allclose(
        torch.remainder(r[:, 2] - psi_fk + math.pi, 2 * math.pi),
        torch.full((32,), math.pi, dtype=torch.float64),
        atol=1e-12,
    )


def test_single_pass_results_agree(arm, generic):
    for chain in (arm, generic):
        q = _rand_q(chain, 6, seed=11)
        T, J = chain.transforms_and_jacobian(q)
        assert torch.allclose(T, chain.transforms(q), atol=1e-14)
        assert torch.equal(J, chain.jacobian(q))
    r, J = arm.planar_task(q)
    assert torch.allclose(r, arm.planar_pose(q), atol=1e-14)
    assert torch.equal(J, arm.planar_jacobian(q))


def test_planar_jacobian_matches_finite_differences(arm):
    q = _rand_q(arm, 8, seed=9)
    h = 1e-6
    J = arm.planar_jacobian(q)
    for k in range(3):
        e = torch.zeros(3, dtype=torch.float64)
        e[k] = h
        fd = (arm.planar_pose(q + e) - arm.planar_pose(q - e)) / (2 * h)
        assert (J[:, :, k] - fd).abs().max() < 1e-6


def test_psi_sign_convention(arm):
    # Positive joint1 turns the stretched arm from +x toward +z and increases psi.
    d = 1e-2
    r0 = arm.planar_pose(torch.zeros(3))[0]
    r1 = arm.planar_pose(torch.tensor([d, 0.0, 0.0], dtype=torch.float64))[0]
    reach = sum(LENGTHS)
    assert torch.allclose(r0, torch.tensor([reach, 0.0, 0.0], dtype=torch.float64), atol=1e-15)
    assert r1[2] - r0[2] == pytest.approx(d, abs=1e-15)
    assert r1[1] == pytest.approx(reach * math.sin(d), abs=1e-14)  # tip rises (+z)
    assert r1[0] == pytest.approx(reach * math.cos(d), abs=1e-14)
    tip = arm.forward(torch.tensor([d, 0.0, 0.0], dtype=torch.float64))["end_effector"][0]
    assert tip[2, 0] > 0  # end-effector x axis points up as well
    # Paper's start posture q ~ (5, 95, 5) deg: the arm is raised, psi = 105 deg.
    r = arm.planar_pose(torch.deg2rad(torch.tensor([5.0, 95.0, 5.0], dtype=torch.float64)))[0]
    assert r[1] > 1.0 and r[2] == pytest.approx(math.radians(105.0), abs=1e-14)


def test_non_planar_chain_rejected(generic):
    with pytest.raises(ValueError, match="x-z plane"):
        generic.planar_pose(torch.zeros(3))


# ---------------------------------------------------------------------------- errors
def test_unknown_end_link():
    with pytest.raises(ValueError, match="unknown link 'hand'"):
        KinematicChain(ARM_URDF, ["end_effector", "hand"])


@pytest.mark.parametrize(
    "xml, match",
    [
        ("<robot name='r'><link name='a'/>", "invalid XML"),
        ("<rebot name='r'/>", "not <robot>"),
        (
            "<robot name='r'><link name='a'/><link name='b'/><joint name='j' type='revolute'>"
            "<parent link='a'/><child link='c'/><limit lower='-1' upper='1' effort='1' "
            "velocity='1'/></joint></robot>",
            "unknown link 'c'",
        ),
        (
            "<robot name='r'><link name='a'/><link name='b'/><joint name='j' type='revolute'>"
            "<parent link='a'/><child link='b'/></joint></robot>",
            "limit",
        ),
        (
            "<robot name='r'><link name='a'/><link name='b'/><joint name='j' type='floating'>"
            "<parent link='a'/><child link='b'/></joint></robot>",
            "floating",
        ),
        (
            "<robot name='r'><link name='a'/><link name='b'/><joint name='j' type='revolute'>"
            "<parent link='a'/></joint></robot>",
            "child",
        ),
    ],
)
def test_malformed_urdf(xml, match):
    with pytest.raises(ValueError, match=match):
        KinematicChain(xml, "a")


def test_bad_paths_and_joint_names(tmp_path):
    with pytest.raises(ValueError, match="not found"):
        KinematicChain(tmp_path / "missing.urdf", "a")
    with pytest.raises(ValueError, match="mimic joint of 'j1'"):
        KinematicChain(GENERIC_URDF, "tool", joints=["j1", "j2"])
    with pytest.raises(ValueError, match="not an actuated joint"):
        KinematicChain(GENERIC_URDF, "tool", joints=["tool_joint"])
    with pytest.raises(ValueError, match="q_fixed"):
        KinematicChain(GENERIC_URDF, "tool", joints=["j1"], q_fixed={"j1": 0.0})
