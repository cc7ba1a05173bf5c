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

from ._ops import sum_last

__all__ = [
    "angles_to_unit",
    "angles_to_unit_jacobian",
    "unit_and_jacobian",
    "unit_to_angles",
    "complement_unit",
    "last_row",
    "append_row",
    "append_unit",
]


def angles_to_unit(theta: Tensor) -> Tensor:
    """Eq. (13): angles ``theta (..., Q-1)`` to unit vectors ``(..., Q)``; differentiable."""
    return _unit(torch.sin(theta), torch.cos(theta))


def _unit(s: Tensor, c: Tensor) -> Tensor:
    """Eq. (13) from ``s = sin theta`` and ``c = cos theta``."""
    if s.shape[-1] == 1:  # Q = 2: (cos, sin), the same values as the products
        return torch.cat([c, s], dim=-1)
    return _products(s, c, s.new_ones(*s.shape[:-1], 1))


def _products(s: Tensor, c: Tensor, ones: Tensor) -> Tensor:
    """Eq. (13) as the products of its definition, ``ones (..., 1)``."""
    sin_prod = torch.cat([ones, torch.cumprod(s, dim=-1)], dim=-1)  # (..., Q)
    cos_tail = torch.cat([c, ones], dim=-1)
    return sin_prod * cos_tail


def angles_to_unit_jacobian(theta: Tensor) -> Tensor:
    """``d a / d theta (..., Q, Q-1)`` of eq. (13), in closed form.

    ``d a_j / d theta_k`` is ``0`` for ``k > j``, ``-prod_{q<j} sin theta_q sin theta_j`` for
    ``k = j`` and ``prod_{q<j, q!=k} sin theta_q cos theta_k cos theta_j`` for ``k < j``
    (``cos theta_Q := 1``); the last is a cumulative product with ``sin theta_k`` swapped for
    ``cos theta_k``, so no division by a vanishing sine is needed.
    """
    return unit_and_jacobian(theta)[1]


def unit_and_jacobian(theta: Tensor) -> tuple[Tensor, Tensor]:
    """Eq. (13) and its Jacobian, :func:`angles_to_unit` and :func:`angles_to_unit_jacobian`
    of ``theta`` from one evaluation of its sines and cosines (the same values)."""
    K = theta.shape[-1]
    s, c = torch.sin(theta), torch.cos(theta)
    if K == 1:  # Q = 2: da/dtheta = (-sin, cos), the general products' values
        return _unit(s, c), torch.cat([-s, c], -1)[..., None]
    ones = theta.new_ones(*theta.shape[:-1], 1)
    a = _products(s, c, ones)
    swap, above, on = _jacobian_masks(K, theta.device)
    # Row k: the sines with the k-th replaced by its cosine; cumulative products along q.
    shape = (*theta.shape, K)
    swapped = torch.where(swap, c[..., None, :].expand(shape), s[..., None, :].expand(shape))
    cp = torch.cat([ones[..., None].expand(*theta.shape, 1), torch.cumprod(swapped, -1)], -1)  # (..., K, Q)
    cos_tail = torch.cat([c, ones], -1)  # (..., Q)
    lower = cp * cos_tail[..., None, :]  # entry [k, j] = d a_j / d theta_k for j > k
    S = torch.cat([ones, torch.cumprod(s, -1)], -1)  # (..., Q): prod_{q<j} sin theta_q
    diag = -S[..., :K] * s  # (..., K)
    Jt = torch.where(above, lower, torch.zeros_like(lower))
    Jt = torch.where(on, diag[..., :, None].expand_as(Jt), Jt)
    return a, Jt.transpose(-1, -2)


_MASKS: dict = {}


def _jacobian_masks(K: int, device: torch.device) -> tuple[Tensor, Tensor, Tensor]:
    """``k == q`` ``(K, K)``, ``j > k`` and ``j == k`` ``(K, K + 1)`` (built once per size and
    device: the Jacobian is taken at every solver iteration)."""
    key = (K, str(device))
    if key not in _MASKS:
        j = torch.arange(K + 1, device=device)
        k = torch.arange(K, device=device)[:, None]
        _MASKS[key] = (torch.eye(K, dtype=torch.bool, device=device), j > k, j == k)
    return _MASKS[key]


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
    return v / (sum_last(v.square(), keepdim=True) + eps**2).sqrt()


def last_row(rows: Tensor) -> Tensor:
    """The unit vector ``(..., R)`` spanning the 1-D complement of ``R - 1`` orthonormal
    ``rows (..., R-1, R)``: the projection of the coordinate axis that projects longest (so it
    is never degenerate). The last row of a full-rank constraint needs no parameters."""
    R = rows.shape[-1]
    eye = torch.eye(R, dtype=rows.dtype, device=rows.device)
    Pp = eye - rows.transpose(-1, -2) @ rows  # (..., R, R), symmetric
    # longest projected axis (argmax on a contiguous copy: on the strided diagonal view it is
    # slower; design notes, "Contiguous argmax in last_row")
    k = Pp.diagonal(dim1=-2, dim2=-1).contiguous().argmax(-1, keepdim=True)
    v = torch.gather(Pp, -1, k[..., None].expand(*Pp.shape[:-1], 1)).squeeze(-1)
    return v / v.norm(dim=-1, keepdim=True).clamp_min(torch.finfo(v.dtype).tiny)


def append_row(prev: Tensor, theta: Tensor) -> Tensor:
    """Rows ``(B, N, s, R)``: ``prev (B, N, s-1, R)`` and the new unit row of angles ``theta``
    (eq. 13) inside their orthogonal complement; when that complement is 1-D the row is
    determined and ``theta`` is ignored."""
    R = prev.shape[-1]
    if prev.shape[-2] == R - 1:
        return torch.cat([prev, last_row(prev)[..., None, :]], dim=-2)
    return append_unit(prev, angles_to_unit(theta))


def append_unit(prev: Tensor, a: Tensor) -> Tensor:
    """``prev`` and the unit vector ``a`` projected into their orthogonal complement."""
    return torch.cat([prev, complement_unit(a, prev)[..., None, :]], dim=-2)
