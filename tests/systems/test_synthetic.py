"""Synthetic systems (torch_constraints.systems.synthetic): eq. (1)-(3) hold for the ground truth."""

from __future__ import annotations

import pytest
import torch

from torch_constraints.systems import synthetic


@pytest.mark.parametrize("per", ["point", "trajectory"])
@pytest.mark.parametrize("Q, S, policy", [(3, 1, "nonlinear"), (7, 3, "linear")])
def test_constant_constraint_ground_truth(Q, S, policy, per):
    d = synthetic.constant_constraint(Q, S, 200, policy=policy, per=per, seed=4)
    assert d.X.shape == d.U.shape == (200, Q) and d.A.shape == (200, S, Q)
    A = d.A[0]
    torch.testing.assert_close(A @ A.T, torch.eye(S, dtype=A.dtype))  # orthonormal rows
    N = d.N[0]
    torch.testing.assert_close(N @ N, N)
    torch.testing.assert_close(N, N.T)
    torch.testing.assert_close(d.U, d.u_ts + d.u_ns)
    torch.testing.assert_close(d.u_ns, d.pi @ N.T)
    assert float((d.u_ns @ A.T).abs().max()) < 1e-12  # the null-space part has no task motion
    if per == "trajectory":  # Euler roll-outs: x_{t+1} = x_t + dt u_t within a trajectory
        same = d.traj[1:] == d.traj[:-1]
        torch.testing.assert_close((d.X[1:] - d.X[:-1])[same], 0.05 * d.U[:-1][same])
    # the same system for every seed, other states
    e = synthetic.constant_constraint(Q, S, 200, policy=policy, per=per, seed=5)
    assert torch.equal(e.A, d.A) and not torch.equal(e.X, d.X)


def test_curve_normal_ground_truth_and_task_scale():
    d = synthetic.curve_normal(300, task_scale=0.1, seed=1)
    a = d.A[:, 0]
    torch.testing.assert_close(a.norm(dim=-1), torch.ones(300, dtype=a.dtype))
    torch.testing.assert_close(d.N @ d.N, d.N)
    assert float((d.u_ns * a).sum(-1).abs().max()) < 1e-12
    ratio = d.u_ts.square().sum(-1).mean().sqrt() / d.u_ns.square().sum(-1).mean().sqrt()
    assert float(ratio) == pytest.approx(0.1)


def test_bad_arguments():
    with pytest.raises(ValueError, match="below Q"):
        synthetic.constant_constraint(3, 3)
    with pytest.raises(ValueError, match="policy"):
        synthetic.constant_constraint(3, 1, policy="cubic")
    with pytest.raises(ValueError, match="task_scale"):
        synthetic.curve_normal(task_scale=0.0)
