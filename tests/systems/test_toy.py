"""Tests of the toy system's data generator (paper §IV-A, torch_constraints.systems.toy)."""

import math

import pytest
import torch

from torch_constraints.systems import toy

DT = torch.float64


@pytest.mark.parametrize("constraint", ["constant", "state_dependent"])
@pytest.mark.parametrize("policy", toy.POLICIES)
def test_ground_truth_decomposition(policy, constraint):
    """``u = u_ts + u_ns`` with ``u_ts = a b`` along the unit row ``a`` and ``u_ns = N pi``,
    ``N = I - a a^T`` a projector that annihilates ``a``; states in ``[-1, 1]^2``."""
    d = toy.generate(policy, 50, trials=3, seed=1, constraint=constraint)
    assert d.X.shape == d.U.shape == (3, 50, 2) and d.A.shape == (3, 50, 1, 2) and d.N.shape == (3, 50, 2, 2)
    assert bool((d.X.abs() <= 1).all())
    a = d.A[..., 0, :]
    torch.testing.assert_close(a.norm(dim=-1), torch.ones(3, 50, dtype=DT))
    torch.testing.assert_close(d.U, d.u_ts + d.u_ns)
    torch.testing.assert_close(d.u_ts, a * d.b)
    torch.testing.assert_close(d.u_ns, (d.N @ d.pi[..., None])[..., 0])
    torch.testing.assert_close(d.pi, toy.toy_policy(policy, d.X))
    torch.testing.assert_close(d.N @ d.N, d.N)
    assert float((d.N @ a[..., None]).abs().max()) < 1e-15
    assert float((a * d.u_ns).sum(-1).abs().max()) < 1e-14  # u_ns in the null space


def test_constant_and_state_dependent_angles():
    const = toy.generate("linear", 40, trials=2, seed=2)
    ang = torch.atan2(const.A[..., 0, 1], const.A[..., 0, 0])
    torch.testing.assert_close(ang, const.theta[:, None].expand(2, 40))
    assert bool(((const.theta >= 0) & (const.theta <= math.pi)).all())
    sd = toy.generate("linear", 40, trials=2, seed=2, constraint="state_dependent")
    want = math.pi / 3 + 0.6 * sd.X[..., 0] + 0.4 * sd.X[..., 1]
    torch.testing.assert_close(torch.atan2(sd.A[..., 0, 1], sd.A[..., 0, 0]), want)
    assert bool(sd.theta.isnan().all())


def test_policies_by_hand():
    X = torch.tensor([[0.5, -0.25], [0.0, 0.0]], dtype=DT)
    lin = toy.toy_policy("linear", X)  # -L (x, 1), L = ((2, 4, 0), (1, 3, -1))
    torch.testing.assert_close(lin, torch.tensor([[0.0, 1.25], [0.0, 1.0]], dtype=DT))
    lc = toy.toy_policy("limit_cycle", X)  # rho' = rho (0.75 - rho^2), phi' = 1
    r2 = 0.5**2 + 0.25**2
    torch.testing.assert_close(
        lc[0], torch.tensor([(0.75 - r2) * 0.5 + 0.25, (0.75 - r2) * -0.25 + 0.5], dtype=DT)
    )
    torch.testing.assert_close(lc[1], torch.zeros(2, dtype=DT))
    sin = toy.toy_policy("sinusoidal", X[1:])  # z = (0, pi/2): (cos 0 cos pi/2, -sin 0 sin pi/2)
    torch.testing.assert_close(sin, torch.zeros(1, 2, dtype=DT), atol=1e-15, rtol=0)
    with pytest.raises(ValueError, match="policy"):
        toy.toy_policy("spiral", X)
    with pytest.raises(ValueError, match="constraint"):
        toy.generate("linear", 10, constraint="wobbly")


def test_seeds_given_angles_and_noise():
    """The same seed gives the same data; given angles keep the rest of the draw; noise changes
    ``U`` only, the ground truth stays clean."""
    a, b = (
        toy.generate("limit_cycle", 30, trials=2, seed=5),
        toy.generate("limit_cycle", 30, trials=2, seed=5),
    )
    assert torch.equal(a.X, b.X) and torch.equal(a.U, b.U)
    assert not torch.equal(a.X, toy.generate("limit_cycle", 30, trials=2, seed=6).X)
    theta = torch.tensor([0.3, 2.0], dtype=DT)
    t = toy.generate("limit_cycle", 30, trials=2, seed=5, theta=theta)
    assert torch.equal(t.X, a.X) and torch.equal(t.theta, theta)
    noisy = toy.generate("limit_cycle", 30, trials=2, seed=5, noise=0.1)
    assert torch.equal(noisy.u_ns, a.u_ns) and torch.equal(noisy.u_ts, a.u_ts)
    assert not torch.allclose(noisy.U, a.U)
    assert torch.equal(a[1].X, a.X[1])
