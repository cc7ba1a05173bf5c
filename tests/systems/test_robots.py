"""Robot descriptions the project did not write (issue 23): the KUKA LBR iiwa and the Franka
Panda of the pybullet package, read from the installed ``pybullet_data`` through the library's
URDF path: FK against yourdfpy, geometric Jacobians against finite differences."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import torch_constraints as tc
from torch_constraints.systems import robots

pytest.importorskip(
    "pybullet_data", reason='the robot descriptions need pybullet: pip install -e ".[robots]"'
)

ROOT = Path(__file__).resolve().parents[2]


def random_q(chain, n: int, seed: int) -> torch.Tensor:
    """``n`` configurations uniform within the joint limits."""
    lo, hi = chain.limits.clamp(-torch.pi, torch.pi).unbind(-1)  # (D, 2); continuous: [-pi, pi]
    g = torch.Generator().manual_seed(seed)
    return lo + (hi - lo) * torch.rand(n, chain.n_joints, generator=g, dtype=torch.float64)


def fd_jacobian(chain, q: torch.Tensor, h: float = 1e-5) -> torch.Tensor:
    """Central differences of the tool pose: ``dp/dq`` and ``vee(dR/dq R^T)``, ``(N, 6, D)``."""
    T = chain.transforms(q)[:, 0]
    J = torch.zeros(q.shape[0], 6, q.shape[1], dtype=torch.float64)
    for k in range(q.shape[1]):
        e = torch.zeros(q.shape[1], dtype=torch.float64)
        e[k] = h
        dT = (chain.transforms(q + e)[:, 0] - chain.transforms(q - e)[:, 0]) / (2 * h)
        W = dT[:, :3, :3] @ T[:, :3, :3].transpose(-1, -2)
        J[:, :3, k] = dT[:, :3, 3]
        J[:, 3:, k] = torch.stack([W[:, 2, 1], W[:, 0, 2], W[:, 1, 0]], -1)
    return J


@pytest.fixture(scope="module", params=list(robots.ROBOTS))
def robot(request):
    return request.param, robots.chain(request.param)


def test_descriptions_are_read_from_the_installed_package(robot):
    name, chain = robot
    path = robots.urdf_file(name)
    assert path.is_file() and "pybullet_data" in path.parts
    tracked = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True).stdout.split()
    assert not [t for t in tracked if t.endswith(path.name)], "a copy of the description is in the repository"
    assert chain.n_joints == 7 and chain.joint_names == list(robots.ROBOTS[name].joints)


def test_fk_matches_yourdfpy(robot):
    name, chain = robot
    q = random_q(chain, 12, seed=1)
    got = chain.transforms(q)[:, 0].numpy()
    cfg = chain.actuated_configuration(q)
    link = robots.ROBOTS[name].tool_link
    ref = np.empty_like(got)
    for n, c in enumerate(cfg):
        chain.urdf.update_cfg(c)
        ref[n] = chain.urdf.get_transform(link, chain.base_link)
    assert np.abs(got - ref).max() < 1e-12


def test_jacobian_matches_finite_differences(robot):
    name, chain = robot
    q = random_q(chain, 8, seed=2)
    J = chain.jacobian(q)
    assert J.shape == (8, 6, 7)
    assert float((J - fd_jacobian(chain, q)).abs().max()) <= 1e-8
    # a 7-joint arm away from singularities: the 6 rows are independent (a 1-D self-motion)
    assert bool((torch.linalg.matrix_rank(J) == 6).all())


def test_candidate_rows_from_the_kuka_description():
    """Algorithm 1's candidate rows from the third-party file: all six Jacobian rows of the
    tool link (none is identically zero), the model file holding the URDF's text."""
    f = tc.JacobianRows(robots.urdf_file("kuka_iiwa"), "lbr_iiwa_link_7")
    assert f.row_names == [f"lbr_iiwa_link_7:{r}" for r in ("v_x", "v_y", "v_z", "w_x", "w_y", "w_z")]
    q = random_q(robots.chain("kuka_iiwa"), 3, seed=3)
    torch.testing.assert_close(f(q), robots.chain("kuka_iiwa").jacobian(q), rtol=0, atol=1e-14)


def test_no_stderr_noise_and_clear_errors():
    """Loading prints nothing (pk's parser reports pybullet's extra tags otherwise); unknown
    names and a missing pybullet are errors that say what to do."""
    code = "from torch_constraints.systems import robots; robots.chain('franka_panda')"
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0 and p.stderr == "", p.stderr[-2000:]
    with pytest.raises(ValueError, match="unknown robot 'ur5'; known: kuka_iiwa, franka_panda"):
        robots.urdf_file("ur5")
    code = "import sys; sys.modules['pybullet_data'] = None\n"
    code += "from torch_constraints.systems import robots\nrobots.data_dir()"
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert p.returncode == 1 and 'pip install -e ".[robots]"' in p.stderr
