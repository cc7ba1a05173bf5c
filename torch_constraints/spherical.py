"""Unit vectors from spherical angles (paper eq. 13) and orthogonal complements.

A unit vector ``a in S^{Q-1}`` is parametrised by ``Q - 1`` angles:

.. math::
    a_1 = \\cos\\theta_1,\\; a_2 = \\sin\\theta_1\\cos\\theta_2,\\; \\dots,\\;
    a_{Q-1} = \\prod_{q=1}^{Q-2}\\sin\\theta_q \\cos\\theta_{Q-1},\\;
    a_Q = \\prod_{q=1}^{Q-1}\\sin\\theta_q .
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["angles_to_unit", "unit_to_angles", "complement_unit"]


def angles_to_unit(theta: Tensor) -> Tensor:
    """Eq. (13): angles ``theta (..., Q-1)`` to unit vectors ``(..., Q)``; differentiable."""
    ones = theta.new_ones(*theta.shape[:-1], 1)
    sin_prod = torch.cat([ones, torch.cumprod(torch.sin(theta), dim=-1)], dim=-1)  # (..., Q)
    cos_tail = torch.cat([torch.cos(theta), ones], dim=-1)
    return sin_prod * cos_tail


def unit_to_angles(a: Tensor) -> Tensor:
    """Inverse of eq. (13): vectors ``a (..., Q)`` (normalised here) to angles ``(..., Q-1)``.

    ``theta_q = atan2(||a_{q+1:}||, a_q)`` for ``q < Q-1`` and
    ``theta_{Q-1} = atan2(a_Q, a_{Q-1})``, so ``angles_to_unit(unit_to_angles(a)) == a``.
    """
    a = a / a.norm(dim=-1, keepdim=True).clamp_min(torch.finfo(a.dtype).tiny)
    Q = a.shape[-1]
    if Q == 1:
        return a[..., :0]
    # Norms of the tails a_{q+1:}, q = 1..Q-2, via a reversed cumulative sum of squares.
    tail = torch.flip(torch.cumsum(torch.flip(a.square(), [-1]), -1), [-1]).clamp_min(0).sqrt()
    first = torch.atan2(tail[..., 1 : Q - 1], a[..., : Q - 2])
    last = torch.atan2(a[..., Q - 1], a[..., Q - 2])[..., None]
    return torch.cat([first, last], dim=-1)


def complement_unit(v: Tensor, rows: Tensor | None, eps: float | None = None) -> Tensor:
    """Project ``v (..., R)`` onto the orthogonal complement of orthonormal ``rows (..., S, R)``
    and normalise: the new row is orthonormal to the earlier ones by construction (Alg. 1/2).

    ``eps`` guards the norm where ``v`` falls into the span of ``rows`` (a degenerate set of
    angles); the result is then short rather than NaN.
    """
    if rows is not None and rows.shape[-2] > 0:
        v = v - torch.einsum("...sr,...s->...r", rows, torch.einsum("...sr,...r->...s", rows, v))
    eps = eps if eps is not None else torch.finfo(v.dtype).eps
    return v / (v.square().sum(-1, keepdim=True) + eps**2).sqrt()
