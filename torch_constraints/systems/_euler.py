"""Explicit-Euler recording shared by the simulated systems."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch

from ._record import NpzMixin


def as_generator(seed: int | torch.Generator | None) -> torch.Generator | None:
    """``seed`` of the systems' ``generate``: an int (a fresh seeded generator), a
    ``torch.Generator`` (used as is) or ``None`` (the global RNG)."""
    if seed is None or isinstance(seed, torch.Generator):
        return seed
    return torch.Generator().manual_seed(int(seed))


@dataclass
class TrajectoryData(NpzMixin):
    """Fields every simulated trajectory set has (``M`` points, trajectory-major); the systems'
    data classes add their settings and document the shapes."""

    X: torch.Tensor
    U: torch.Tensor
    A: torch.Tensor
    N: torch.Tensor
    pi: torch.Tensor
    u_ns: torch.Tensor
    u_ts: torch.Tensor
    b: torch.Tensor
    r: torch.Tensor
    r_target: torch.Tensor
    traj: torch.Tensor
    step: torch.Tensor
    q_traj: torch.Tensor

    def __len__(self) -> int:
        return self.X.shape[0]


def euler_records(
    step: Callable[[torch.Tensor], dict[str, torch.Tensor]], q: torch.Tensor, n_steps: int, dt: float
) -> tuple[Callable[[str], torch.Tensor], torch.Tensor]:
    """Run ``q <- q + dt * u`` for ``n_steps`` from ``q (T, D)``, where ``step(q)`` returns a
    dict of per-trajectory records with the action under ``"u"``.

    Returns ``stack(key)``, the records of ``key`` (and ``"X"``, the states) as
    ``(T * n_steps, ...)`` trajectory-major, and the states ``(T, n_steps + 1, D)``.
    """
    qs, recs = [q], []
    for _ in range(n_steps):
        rec = step(q)
        rec["X"] = q
        recs.append(rec)
        q = q + dt * rec["u"]
        qs.append(q)
    T = qs[0].shape[0]

    def stack(key: str) -> torch.Tensor:  # (n_steps, T, ...) -> (T * n_steps, ...)
        x = torch.stack([rec[key] for rec in recs], dim=1)
        return x.reshape(T * n_steps, *x.shape[2:])

    return stack, torch.stack(qs, dim=1)
