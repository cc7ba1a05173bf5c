"""Tests of the spherical parametrisation of unit vectors (paper eq. 13), its closed-form
Jacobian and orthogonal complements (torch_constraints.spherical)."""

import math

import pytest
import torch
from helpers import jvp_jacobian

from torch_constraints import angles_to_unit, unit_to_angles
from torch_constraints.spherical import _products, angles_to_unit_jacobian, complement_unit, unit_and_jacobian

DT = torch.float64


def _gen(seed):
    return torch.Generator().manual_seed(seed)


@pytest.mark.parametrize("Q", [1, 2, 3, 4, 5, 6])
def test_angles_to_unit_gives_unit_vectors(Q):
    theta = 4 * math.pi * torch.rand(5, 7, Q - 1, generator=_gen(Q), dtype=DT) - 2 * math.pi
    a = angles_to_unit(theta)
    assert a.shape == (5, 7, Q)
    assert torch.allclose(a.norm(dim=-1), torch.ones(5, 7, dtype=DT), atol=1e-14)


def test_q1_is_the_scalar_one():
    a = angles_to_unit(torch.zeros(3, 0, dtype=DT))
    assert torch.equal(a, torch.ones(3, 1, dtype=DT))
    assert unit_to_angles(torch.tensor([[2.0], [0.5]], dtype=DT)).shape == (2, 0)


def test_eq13_by_hand_q3():
    t1, t2 = 0.7, -2.1
    a = angles_to_unit(torch.tensor([t1, t2], dtype=DT))
    want = [math.cos(t1), math.sin(t1) * math.cos(t2), math.sin(t1) * math.sin(t2)]
    assert a.tolist() == pytest.approx(want, abs=1e-15)


def test_eq13_by_hand_q5():
    t = [0.3, 1.2, -0.4, 2.5]
    s, c = [math.sin(v) for v in t], [math.cos(v) for v in t]
    want = [
        c[0],
        s[0] * c[1],
        s[0] * s[1] * c[2],
        s[0] * s[1] * s[2] * c[3],
        s[0] * s[1] * s[2] * s[3],
    ]
    assert angles_to_unit(torch.tensor(t, dtype=DT)).tolist() == pytest.approx(want, abs=1e-15)


def test_eq13_special_angles():
    # theta = 0 gives e_1; theta_1 = pi/2, theta_2 = 0 gives e_2 (Q = 3).
    assert angles_to_unit(torch.zeros(2, dtype=DT)).tolist() == pytest.approx([1, 0, 0])
    half = torch.tensor([math.pi / 2, 0.0], dtype=DT)
    assert angles_to_unit(half).tolist() == pytest.approx([0, 1, 0], abs=1e-15)
    both = torch.tensor([math.pi / 2, math.pi / 2], dtype=DT)
    assert angles_to_unit(both).tolist() == pytest.approx([0, 0, 1], abs=1e-15)


@pytest.mark.parametrize("Q", [2, 3, 4, 6])
def test_round_trip_random_vectors(Q):
    v = torch.randn(200, Q, generator=_gen(10 + Q), dtype=DT) * 3  # any sign, not normalised
    assert bool((v < 0).any())
    a = angles_to_unit(unit_to_angles(v))
    assert torch.allclose(a, v / v.norm(dim=-1, keepdim=True), atol=1e-13)
    # and unit vectors from angles map back to the same unit vectors
    theta = 4 * math.pi * torch.rand(100, Q - 1, generator=_gen(Q), dtype=DT) - 2 * math.pi
    a = angles_to_unit(theta)
    assert torch.allclose(angles_to_unit(unit_to_angles(a)), a, atol=1e-13)


@pytest.mark.parametrize("Q", [2, 3, 5])
def test_round_trip_axis_and_near_axis_vectors(Q):
    eye = torch.eye(Q, dtype=DT)
    noise = 1e-9 * torch.randn(Q, Q, generator=_gen(Q), dtype=DT)
    vs = torch.cat([eye, -eye, eye + noise, -eye + noise, 1e-5 * (eye - noise)])
    # Vectors with some exactly-zero components in various places.
    mixed = torch.zeros(Q, Q, dtype=DT)
    mixed[:, 0] = -1.0
    mixed[torch.arange(Q), torch.arange(Q)] += 2.0  # (1, 0, ..), (-1, 2, 0, ..), ...
    vs = torch.cat([vs, mixed])
    theta = unit_to_angles(vs)
    assert bool(torch.isfinite(theta).all())
    a = angles_to_unit(theta)
    assert torch.allclose(a, vs / vs.norm(dim=-1, keepdim=True), atol=1e-13)


def test_unit_to_angles_ranges():
    # theta_q in [0, pi] for q < Q-1 (a polar angle), theta_{Q-1} in (-pi, pi].
    v = torch.randn(500, 4, generator=_gen(3), dtype=DT)
    th = unit_to_angles(v)
    assert bool((th[:, :-1] >= 0).all() and (th[:, :-1] <= math.pi).all())
    assert bool((th[:, -1] > -math.pi).all() and (th[:, -1] <= math.pi).all())


def test_angles_to_unit_gradcheck():
    theta = torch.randn(3, 4, generator=_gen(4), dtype=DT, requires_grad=True)
    assert torch.autograd.gradcheck(angles_to_unit, (theta,))
    assert torch.autograd.gradgradcheck(angles_to_unit, (theta,))


def test_unit_to_angles_gradcheck_and_finite_grad():
    v = torch.randn(3, 4, generator=_gen(5), dtype=DT, requires_grad=True)
    assert torch.autograd.gradcheck(unit_to_angles, (v,))
    # Gradients of a loss through the round trip are finite.
    theta = (2 * torch.rand(6, 2, generator=_gen(6), dtype=DT)).requires_grad_(True)
    angles_to_unit(theta).sum().backward()
    assert bool(torch.isfinite(theta.grad).all())


@pytest.mark.parametrize("S,Q", [(0, 3), (1, 3), (2, 3), (2, 5), (4, 6)])
def test_complement_unit_is_orthonormal_to_rows(S, Q):
    g = _gen(100 * S + Q)
    batch = 8
    rows = torch.linalg.qr(torch.randn(batch, Q, S, generator=g, dtype=DT))[0].transpose(-1, -2)
    v = torch.randn(batch, Q, generator=g, dtype=DT)
    out = complement_unit(v, rows)
    assert out.shape == (batch, Q)
    assert torch.allclose(out.norm(dim=-1), torch.ones(batch, dtype=DT), atol=1e-12)
    if S:
        assert float(torch.einsum("bsq,bq->bs", rows, out).abs().max()) < 1e-12
    # It is the normalised projection of v onto the complement of the rows.
    proj = v - torch.einsum("bsq,bs->bq", rows, torch.einsum("bsq,bq->bs", rows, v))
    assert torch.allclose(out, proj / proj.norm(dim=-1, keepdim=True), atol=1e-12)


def test_complement_unit_without_rows_normalises():
    v = torch.tensor([[3.0, 4.0], [0.0, -2.0]], dtype=DT)
    assert torch.allclose(complement_unit(v, None), torch.tensor([[0.6, 0.8], [0.0, -1.0]], dtype=DT))


def test_complement_unit_degenerate_is_finite():
    # v in the span of the rows: the result is short but finite (no NaN).
    rows = torch.eye(3, dtype=DT)[None, :2]
    v = torch.tensor([[1.0, 2.0, 0.0]], dtype=DT)
    out = complement_unit(v, rows)
    assert bool(torch.isfinite(out).all())
    assert float(out.norm()) < 1e-6


@pytest.mark.parametrize("K", [1, 2, 3, 5])
def test_spherical_jacobian(K):
    theta = torch.randn(4, 6, K, dtype=DT, generator=torch.Generator().manual_seed(K))
    assert torch.allclose(angles_to_unit_jacobian(theta), jvp_jacobian(angles_to_unit, theta), atol=1e-13)


@pytest.mark.parametrize("K", [1, 2, 3, 5])
def test_unit_and_jacobian_are_the_separate_functions_to_the_bit(K):
    """One sin/cos evaluation for both (the solvers' path) changes no value; for Q = 2 the
    short form (cos, sin) is the general cumulative product's value exactly."""
    theta = torch.randn(3, 7, K, dtype=DT, generator=torch.Generator().manual_seed(K))
    theta[0, 0] = 0.0  # exact zeros and signs of sine/cosine
    a, J = unit_and_jacobian(theta)
    assert torch.equal(a, angles_to_unit(theta))
    assert torch.equal(J, angles_to_unit_jacobian(theta))
    general = _products(torch.sin(theta), torch.cos(theta), theta.new_ones(*theta.shape[:-1], 1))
    assert torch.equal(a, general)
