"""Tests for the project's AR10 right-hand description, ``urdf/ar10.urdf``.

The model is used for the Sec. IV-C experiment of Lin, Ray & Howard (ICRA 2017):
the task space is the thumb-tip position (joints ``thumb_rotate``, ``thumb_flex``)
and the middle finger (``middle_mcp``, ``middle_pip``; ``middle_dip`` mimics
``middle_pip``) moves in the null space.

When the manufacturer's description is available beside the repository
(``../shared/reference/ar10/ar10.urdf``) the fingertip positions of both files are
compared over random joint angles.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest
import pytorch_kinematics as pk
import torch
import yourdfpy

REPO_ROOT = Path(__file__).resolve().parents[1]
URDF_PATH = REPO_ROOT / "urdf" / "ar10.urdf"
VENDOR_DIR = Path(__file__).resolve().parents[1].parent / "shared/reference/ar10"
VENDOR_URDF = VENDOR_DIR / "ar10.urdf"

ROOT = "wrist"
THUMB_JOINTS = ("thumb_rotate", "thumb_flex")
MIDDLE_JOINTS = ("middle_mcp", "middle_pip")
FINGERS = ("index", "middle", "ring", "little")
ACTUATED = THUMB_JOINTS + tuple(f"{f}_{j}" for f in FINGERS for j in ("mcp", "pip"))
MIMIC_MULTIPLIER = 0.49
MIMIC_OFFSET = 0.16

# (axis, lower, upper) in radians, as published by the manufacturer.
EXPECTED_JOINTS = {
    "thumb_rotate": ((-1.0, 0.0, 0.0), 0.85, 2.15),
    "thumb_flex": ((1.0, 0.0, 0.0), 0.34, 1.5),
    **{f"{f}_{j}": ((-1.0, 0.0, 0.0), 0.17, 1.57) for f in FINGERS for j in ("mcp", "pip", "dip")},
}

# Our joint / tip names -> the manufacturer's (ar10.urdf, release 1.2).
VENDOR_JOINT = {
    "thumb_rotate": "servo0",
    "thumb_flex": "servo1",
    "little_mcp": "servo2",
    "little_pip": "servo3",
    "ring_mcp": "servo4",
    "ring_pip": "servo5",
    "middle_mcp": "servo6",
    "middle_pip": "servo7",
    "index_mcp": "servo8",
    "index_pip": "servo9",
}
VENDOR_TIP = {
    "thumb_tip": "thumbtip",
    "little_tip": "fingertip1",
    "ring_tip": "fingertip2",
    "middle_tip": "fingertip3",
    "index_tip": "fingertip4",
}
VENDOR_ROOT = "wrist_plate"
# (child, parent) links of the vendor's middle-finger distal (mimic) joint "tip3".
VENDOR_MIDDLE_DIP_LINKS = ("finger3.1c", "finger3.1b")

N_SAMPLES = 200


def _load(path: Path) -> yourdfpy.URDF:
    return yourdfpy.URDF.load(
        str(path),
        build_scene_graph=True,
        load_meshes=False,
        build_collision_scene_graph=False,
        load_collision_meshes=False,
    )


@pytest.fixture(scope="module")
def hand() -> yourdfpy.URDF:
    return _load(URDF_PATH)


@pytest.fixture(scope="module")
def vendor() -> yourdfpy.URDF:
    if not VENDOR_URDF.is_file():
        pytest.skip(f"manufacturer's AR10 description not available at {VENDOR_DIR}")
    return _load(VENDOR_URDF)


def _limits(urdf: yourdfpy.URDF, names) -> np.ndarray:
    return np.array([[urdf.joint_map[n].limit.lower, urdf.joint_map[n].limit.upper] for n in names])


def _random_configs(urdf: yourdfpy.URDF, names, n: int, seed: int) -> np.ndarray:
    """``n`` joint vectors uniform in the limits (plus the limit-box corners if <= 4 joints)."""
    lim = _limits(urdf, names)
    rng = np.random.default_rng(seed)
    q = rng.uniform(lim[:, 0], lim[:, 1], size=(n, len(names)))
    if len(names) <= 4:
        corners = np.array(list(itertools.product(*lim)))
        q = np.concatenate([q, corners])
    return q


def _position(urdf: yourdfpy.URDF, cfg: dict, frame: str, root: str = ROOT) -> np.ndarray:
    urdf.update_cfg(cfg)
    return urdf.get_transform(frame, root)[:3, 3].copy()


def _x_rotation_angle(urdf: yourdfpy.URDF, child: str, parent: str) -> float:
    """Angle of the (pure x-axis) rotation of ``child`` relative to ``parent``."""
    R = urdf.get_transform(child, parent)[:3, :3]
    assert np.allclose(R[:, 0], [1.0, 0.0, 0.0], atol=1e-12)
    return float(np.arctan2(R[2, 1], R[1, 1]))


# --------------------------------------------------------------------------- loading


def test_loads_with_yourdfpy(hand):
    if hasattr(hand, "validate"):
        assert hand.validate(), getattr(hand, "_errors", None)
    assert hand.base_link == ROOT
    assert set(hand.actuated_joint_names) == set(ACTUATED)
    for tip in ("thumb_tip", "middle_tip", "index_tip", "ring_tip", "little_tip", "palm"):
        assert tip in hand.link_map


def test_joint_axes_limits_and_mimic(hand):
    for name, (axis, lower, upper) in EXPECTED_JOINTS.items():
        joint = hand.joint_map[name]
        assert joint.type == "revolute", name
        np.testing.assert_allclose(joint.axis, axis, err_msg=name)
        assert (joint.limit.lower, joint.limit.upper) == pytest.approx((lower, upper)), name
    for finger in FINGERS:
        mimic = hand.joint_map[f"{finger}_dip"].mimic
        assert mimic is not None
        assert mimic.joint == f"{finger}_pip"
        assert mimic.multiplier == pytest.approx(MIMIC_MULTIPLIER)
        assert mimic.offset == pytest.approx(MIMIC_OFFSET)
    for tip in ("thumb_tip", "middle_tip"):
        assert hand.joint_map[f"{tip}_joint"].type == "fixed"


def test_yourdfpy_applies_mimic(hand):
    for q in (0.17, 0.9, 1.57):
        hand.update_cfg({"middle_pip": q})
        # The finger joints rotate about -x, so the x-rotation angle is -q_dip.
        angle = -_x_rotation_angle(hand, "middle_distal", "middle_intermediate")
        assert angle == pytest.approx(MIMIC_MULTIPLIER * q + MIMIC_OFFSET, abs=1e-12)


def test_loads_with_pytorch_kinematics_and_agrees(hand):
    chain = pk.build_chain_from_urdf(URDF_PATH.read_bytes()).to(dtype=torch.float64)
    names = chain.get_joint_parameter_names()
    # pytorch-kinematics ignores <mimic>: the dip joints are free parameters that the
    # caller must set to 0.49 * q_pip + 0.16.
    assert set(names) == set(ACTUATED) | {f"{f}_dip" for f in FINGERS}

    q = _random_configs(hand, ACTUATED, 20, seed=3)
    cfgs = [dict(zip(ACTUATED, row, strict=True)) for row in q]
    th = torch.zeros(len(cfgs), len(names), dtype=torch.float64)
    for i, cfg in enumerate(cfgs):
        full = dict(cfg)
        for f in FINGERS:
            full[f"{f}_dip"] = MIMIC_MULTIPLIER * cfg[f"{f}_pip"] + MIMIC_OFFSET
        th[i] = torch.tensor([full[n] for n in names], dtype=torch.float64)
    fk = chain.forward_kinematics(th)
    for tip in ("thumb_tip", "middle_tip"):
        got = fk[tip].get_matrix()[:, :3, 3].numpy()
        want = np.stack([_position(hand, cfg, tip) for cfg in cfgs])
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-7, err_msg=tip)


# --------------------------------------------------------------- manufacturer's model


def test_matches_vendor_description(hand, vendor):
    assert vendor.base_link == VENDOR_ROOT
    np.testing.assert_allclose(_limits(hand, ACTUATED), _limits(vendor, [VENDOR_JOINT[n] for n in ACTUATED]))

    # yourdfpy must apply the vendor's distal coupling itself (there is no way to
    # set a mimic joint through update_cfg), otherwise both files would agree
    # trivially with the coupling missing.
    vendor.update_cfg({"servo7": 1.2})
    child, parent = VENDOR_MIDDLE_DIP_LINKS
    assert -_x_rotation_angle(vendor, child, parent) == pytest.approx(
        MIMIC_MULTIPLIER * 1.2 + MIMIC_OFFSET, abs=1e-12
    )

    q = _random_configs(hand, ACTUATED, N_SAMPLES, seed=0)
    worst = dict.fromkeys(VENDOR_TIP, 0.0)
    for row in q:
        hand.update_cfg(dict(zip(ACTUATED, row, strict=True)))
        vendor.update_cfg({VENDOR_JOINT[n]: v for n, v in zip(ACTUATED, row, strict=True)})
        for ours, theirs in VENDOR_TIP.items():
            a = hand.get_transform(ours, ROOT)[:3, 3]
            b = vendor.get_transform(theirs, VENDOR_ROOT)[:3, 3]
            worst[ours] = max(worst[ours], float(np.abs(a - b).max()))
    assert all(err <= 1e-4 for err in worst.values()), worst


# ------------------------------------------------------------------ task-space checks


def test_thumb_tip_jacobian_has_full_column_rank(hand):
    h = 1e-6
    q = _random_configs(hand, THUMB_JOINTS, N_SAMPLES, seed=1)
    sigma_min = np.inf
    for q0, q1 in q:
        cols = []
        for dq0, dq1 in ((h, 0.0), (0.0, h)):
            plus = _position(hand, {"thumb_rotate": q0 + dq0, "thumb_flex": q1 + dq1}, "thumb_tip")
            minus = _position(hand, {"thumb_rotate": q0 - dq0, "thumb_flex": q1 - dq1}, "thumb_tip")
            cols.append((plus - minus) / (2 * h))
        J = np.stack(cols, axis=1)  # 3 x 2, metres per radian
        sigma_min = min(sigma_min, np.linalg.svd(J, compute_uv=False)[-1])
    # The distal thumb segment is 55 mm long; the smallest singular value over the
    # limits is about 0.04 m/rad.
    assert sigma_min > 0.02, sigma_min


def test_middle_finger_tip_moves_in_one_plane(hand):
    hand.update_cfg({"thumb_rotate": 1.5, "thumb_flex": 0.9})
    q = _random_configs(hand, MIDDLE_JOINTS, N_SAMPLES, seed=2)
    P = np.stack([_position(hand, dict(zip(MIDDLE_JOINTS, row, strict=True)), "middle_tip") for row in q])
    centred = P - P.mean(axis=0)
    _, s, vt = np.linalg.svd(centred, full_matrices=False)
    normal = vt[-1]
    residual = np.abs(centred @ normal).max()
    assert residual < 1e-9, residual
    assert s[1] > 1e-2  # the points really span a plane, not a line
    # The plane is x = const of the wrist/palm frame.
    assert abs(normal[0]) == pytest.approx(1.0, abs=1e-12)
