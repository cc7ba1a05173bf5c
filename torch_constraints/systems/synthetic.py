"""Synthetic systems beyond the paper's: null spaces of any dimension and small task motions.

Both generators follow eq. (1)-(3), ``u = A⁺ b + N π`` with orthonormal rows ``A`` (so
``A⁺ = Aᵀ``), and return the ground truth beside the observations.

* :func:`constant_constraint`: a constant ``A ∈ R^{S×Q}`` (random orthonormal rows, a null space
  of dimension ``Q − S``), the task policy ``b = gain (r* − A x)`` with ``r* ~ U[−2, 2]^S``
  drawn per point (states ``x ~ U(−1, 1)^Q``) or per trajectory (Euler roll-outs), and a
  null-space policy ``π = −L (x, 1)`` (``"linear"``, ``L`` with a positive-definite state part,
  so that roll-outs stay bounded) or that plus a sinusoid of the state (``"nonlinear"``).
* :func:`curve_normal`: in 2-D, the state-dependent unit normal ``a(x)`` of the curve
  ``x₂ = amp sin(freq x₁)``, the task ``b = r* − φ(x)`` (``φ`` the curve's level function), the
  task motion scaled to ``task_scale`` times the null-space motion's RMS.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from ._euler import as_generator
from ._record import NpzMixin

__all__ = ["SyntheticData", "constant_constraint", "curve_normal", "NS_POLICIES"]

NS_POLICIES = ("linear", "nonlinear")


@dataclass
class SyntheticData(NpzMixin):
    """Observations ``X, U (M, Q)`` and ground truth ``A (M, S, Q)``, ``N (M, Q, Q)``, ``pi``,
    ``u_ns``, ``u_ts (M, Q)``; ``traj (M,)`` the trajectory of every point (each point its own
    when drawn per point), for ``groups=``."""

    X: Tensor
    U: Tensor
    A: Tensor
    N: Tensor
    pi: Tensor
    u_ns: Tensor
    u_ts: Tensor
    traj: Tensor

    def __len__(self) -> int:
        return self.X.shape[0]


def _check(name: str, value, low: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise ValueError(f"{name} must be an int >= {low}, got {value!r}")
    return value


def constant_constraint(
    Q: int,
    S: int,
    n: int = 600,
    *,
    policy: str = "linear",
    per: str = "point",
    steps: int = 10,
    gain: float = 0.1,
    dt: float = 0.05,
    system_seed: int = 0,
    seed: int | torch.Generator | None = 0,
    dtype: torch.dtype = torch.float64,
) -> SyntheticData:
    """``n`` observations of a constant rank-``S`` constraint in ``R^Q`` (module docstring).

    ``system_seed`` draws ``A`` and the policies (the same system for every ``seed``); ``seed``
    draws the states and targets. ``per="trajectory"``: ``n // steps`` roll-outs of ``steps``
    Euler steps ``x ← x + dt u`` from ``x₀ ~ U(−1, 1)^Q``, one target per roll-out.
    """
    _check("Q", Q, 2)
    _check("S", S)
    if S >= Q:
        raise ValueError(f"the rank S must be below Q (a null space to learn), got S={S}, Q={Q}")
    if policy not in NS_POLICIES:
        raise ValueError(f"policy must be one of {NS_POLICIES}, got {policy!r}")
    if per not in ("point", "trajectory"):
        raise ValueError(f"per must be 'point' or 'trajectory', got {per!r}")
    g = torch.Generator().manual_seed(int(system_seed))
    A = torch.linalg.qr(torch.randn(Q, Q, generator=g, dtype=dtype))[0][:, :S].T
    N = torch.eye(Q, dtype=dtype) - A.T @ A
    Lm = torch.randn(Q, Q, generator=g, dtype=dtype) / math.sqrt(Q)
    L = torch.cat(
        [Lm @ Lm.T + 0.5 * torch.eye(Q, dtype=dtype), 0.5 * torch.randn(Q, 1, generator=g, dtype=dtype)], 1
    )
    W1 = torch.randn(Q, Q, generator=g, dtype=dtype)
    c = 2 * math.pi * torch.rand(Q, generator=g, dtype=dtype)

    def pi(X: Tensor) -> Tensor:
        out = -torch.cat([X, torch.ones_like(X[:, :1])], 1) @ L.T
        if policy == "nonlinear":
            out = out + torch.sin(math.pi * X @ W1.T / math.sqrt(Q) + c)
        return out

    gen = as_generator(seed)
    if per == "point":
        X = 2 * torch.rand(n, Q, generator=gen, dtype=dtype) - 1
        r = 4 * torch.rand(n, S, generator=gen, dtype=dtype) - 2
        traj = torch.arange(n)
    else:
        _check("steps", steps)
        T = max(1, n // steps)
        x = 2 * torch.rand(T, Q, generator=gen, dtype=dtype) - 1
        r0 = 4 * torch.rand(T, S, generator=gen, dtype=dtype) - 2
        xs = []
        for _ in range(steps):
            xs.append(x)
            u = (gain * (r0 - x @ A.T)) @ A + pi(x) @ N.T
            x = x + dt * u
        X = torch.stack(xs, 1).reshape(-1, Q)
        r = r0.repeat_interleave(steps, 0)
        traj = torch.arange(T).repeat_interleave(steps)
    u_ts = (gain * (r - X @ A.T)) @ A
    P = pi(X)
    u_ns = P @ N.T
    M = len(X)
    return SyntheticData(X, u_ts + u_ns, A.expand(M, S, Q), N.expand(M, Q, Q), P, u_ns, u_ts, traj)


def curve_normal(
    n: int = 400,
    *,
    task_scale: float = 0.1,
    amp: float = 0.5,
    freq: float = 2.0,
    seed: int | torch.Generator | None = 0,
    dtype: torch.dtype = torch.float64,
) -> SyntheticData:
    """``n`` points of the 2-D curve-normal constraint (module docstring), states
    ``x ~ U(−1, 1)²``, targets ``r* ~ U[−2, 2]`` per point, the null-space policy
    ``π = (1 + 0.3 sin πx₂, 0.5 cos πx₁)``."""
    _check("n", n)
    if not task_scale > 0:
        raise ValueError(f"task_scale must be > 0, got {task_scale!r}")
    gen = as_generator(seed)
    X = 2 * torch.rand(n, 2, generator=gen, dtype=dtype) - 1
    r = 4 * torch.rand(n, generator=gen, dtype=dtype) - 2
    grad = torch.stack([-amp * freq * torch.cos(freq * X[:, 0]), torch.ones_like(X[:, 0])], -1)
    a = grad / grad.norm(dim=-1, keepdim=True)
    N = torch.eye(2, dtype=dtype) - a[:, :, None] * a[:, None, :]
    P = torch.stack([1.0 + 0.3 * torch.sin(math.pi * X[:, 1]), 0.5 * torch.cos(math.pi * X[:, 0])], -1)
    u_ns = (N @ P[..., None])[..., 0]
    u_ts = a * (r - (X[:, 1] - amp * torch.sin(freq * X[:, 0])))[:, None]
    u_ts = u_ts * (task_scale * u_ns.square().sum(-1).mean().sqrt() / u_ts.square().sum(-1).mean().sqrt())
    return SyntheticData(X, u_ts + u_ns, a[:, None, :], N, P, u_ns, u_ts, torch.arange(n))
