"""The two-dimensional toy system of §IV-A, with ground truth per point.

``u = a^T b + (I - a a^T) pi(x)`` with a unit constraint vector ``a`` at an angle
``theta ~ U(0, pi)`` per trial (or, for ``constraint="state_dependent"``, at the angle
``pi/3 + 0.6 x_1 + 0.4 x_2``), the task policy ``b = 0.1 (r* - a.x)`` with ``r* ~ U[-2, 2]`` per
point, states ``x ~ U(-1, 1)^2`` and one of the paper's null-space policies:

* ``"linear"``: ``pi = -L (x, 1)`` with ``L = ((2, 4, 0), (1, 3, -1))``;
* ``"limit_cycle"``: ``rho' = rho (rho_0 - rho^2)``, ``phi' = 1``, ``rho_0 = 0.75``;
* ``"sinusoidal"``: ``pi = (cos z1 cos z2, -sin z1 sin z2)``, ``z1 = pi x1``,
  ``z2 = pi (x2 + 1/2)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from ._record import NpzMixin

__all__ = ["POLICIES", "ToyData", "toy_policy", "generate"]

POLICIES = ("linear", "limit_cycle", "sinusoidal")
_L = ((2.0, 4.0, 0.0), (1.0, 3.0, -1.0))


def toy_policy(name: str, X: Tensor) -> Tensor:
    """The null-space policy ``pi(x) (..., 2)`` at ``X (..., 2)``."""
    x1, x2 = X[..., 0], X[..., 1]
    if name == "linear":
        L = torch.tensor(_L, dtype=X.dtype, device=X.device)
        xb = torch.cat([X, torch.ones_like(X[..., :1])], dim=-1)
        return -xb @ L.T
    if name == "limit_cycle":
        rho2 = x1.square() + x2.square()
        radial = 0.75 - rho2  # rho' / rho
        return torch.stack([radial * x1 - x2, radial * x2 + x1], dim=-1)  # phi' = 1
    if name == "sinusoidal":
        z1, z2 = math.pi * x1, math.pi * (x2 + 0.5)
        return torch.stack([torch.cos(z1) * torch.cos(z2), -torch.sin(z1) * torch.sin(z2)], dim=-1)
    raise ValueError(f"policy must be one of {POLICIES}, got {name!r}")


@dataclass
class ToyData(NpzMixin):
    """Observations ``X, U (B, N, 2)`` and ground truth: ``A (B, N, 1, 2)``, ``N (B, N, 2, 2)``,
    ``pi``, ``u_ns``, ``u_ts``, ``b (B, N, 1)``, the angle ``theta (B,)`` of constant
    constraints (``nan`` when state-dependent)."""

    X: Tensor
    U: Tensor
    A: Tensor
    N: Tensor
    pi: Tensor
    u_ns: Tensor
    u_ts: Tensor
    b: Tensor
    theta: Tensor

    def __getitem__(self, idx) -> ToyData:
        return ToyData(*(getattr(self, f)[idx] for f in self.__dataclass_fields__))


def generate(
    policy: str = "limit_cycle",
    n_points: int = 150,
    trials: int = 1,
    seed: int = 0,
    noise: float = 0.0,
    constraint: str = "constant",
    theta: Tensor | None = None,
    dtype: torch.dtype = torch.float64,
) -> ToyData:
    """Draw ``trials`` independent data sets of ``n_points`` points (batched, ``(B, N, .)``).

    Args:
        policy: one of :data:`POLICIES`.
        noise: standard deviation of Gaussian noise added to ``U``, as a fraction of the
            per-dimension standard deviation of the clean ``U`` (ground truth stays clean).
        constraint: ``"constant"`` (angle per trial) or ``"state_dependent"``.
        theta: optional fixed angles ``(B,)`` (to draw test data for the same constraint).
    """
    if constraint not in ("constant", "state_dependent"):
        raise ValueError(f"constraint must be 'constant' or 'state_dependent', got {constraint!r}")
    g = torch.Generator().manual_seed(seed)
    B, N = trials, n_points
    X = 2 * torch.rand(B, N, 2, generator=g, dtype=dtype) - 1
    if theta is None:
        theta = math.pi * torch.rand(B, generator=g, dtype=dtype)
    else:
        theta = torch.as_tensor(theta, dtype=dtype).expand(B).clone()
        torch.rand(B, generator=g, dtype=dtype)  # keep the stream aligned
    if constraint == "constant":
        ang = theta[:, None].expand(B, N)
    else:
        ang = math.pi / 3 + 0.6 * X[..., 0] + 0.4 * X[..., 1]
        theta = torch.full((B,), math.nan, dtype=dtype)
    a = torch.stack([torch.cos(ang), torch.sin(ang)], dim=-1)  # (B, N, 2)
    r_star = 4 * torch.rand(B, N, generator=g, dtype=dtype) - 2
    b = 0.1 * (r_star - (a * X).sum(-1))
    pi = toy_policy(policy, X)
    Nmat = torch.eye(2, dtype=dtype) - a[..., :, None] * a[..., None, :]
    u_ts = a * b[..., None]
    u_ns = torch.einsum("bnij,bnj->bni", Nmat, pi)
    U = u_ts + u_ns
    if noise > 0:
        std = U.std(dim=1, keepdim=True)
        U = U + noise * std * torch.randn(U.shape, generator=g, dtype=dtype)
    return ToyData(X, U, a[..., None, :], Nmat, pi, u_ns, u_ts, b[..., None], theta)
