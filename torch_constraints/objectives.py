"""The paper's objective functions as pure batched functions.

Shapes: ``U, U_ns, U_ts (..., N, Q)``; projections ``N (..., N, Q, Q)``; constraint matrices
``A (..., N, S, Q)``. Every objective is summed over the ``N`` points and keeps leading
batch dimensions.
"""

from __future__ import annotations

import torch
from torch import Tensor

from ._ops import linear_solve, mv, sum_last

__all__ = [
    "eq6",
    "eq6_residual",
    "eq8",
    "eq9",
    "eq10",
    "eq12",
    "row_space_projector",
    "null_space_projector",
]


def eq6_residual(U_ns: Tensor, U: Tensor, eps: float = 1e-9) -> Tensor:
    """Per-point residual of eq. (6), ``(..., N)``.

    With ``P = u_ns u_ns^T / ||u_ns||^2``, ``||P u - u_ns|| = |u_ns.u - ||u_ns||^2| / ||u_ns||``.
    The denominator is ``sqrt(||u_ns||^2 + eps^2)`` so the residual stays finite where
    ``u_ns -> 0``; ``eps`` is in the units of ``U`` (the library normalises ``U`` first).
    """
    sq = sum_last(U_ns.square())
    return (sum_last(U_ns * U) - sq) / (sq + eps**2).sqrt()


def eq6(U_ns: Tensor, U: Tensor, eps: float = 1e-9) -> Tensor:
    """Eq. (6): ``sum_n ||P_n u_n - u_ns_n||^2``, the null-space component objective."""
    return eq6_residual(U_ns, U, eps).square().sum(-1)


def row_space_projector(A: Tensor, rcond: float = 1e-10) -> Tensor:
    """``A^+ A (..., Q, Q)`` for ``A (..., S, Q)``, the projector onto the row space of ``A``.

    Uses ``A^T (A A^T + delta I)^{-1} A`` with ``delta = rcond * tr(A A^T)``: the true
    pseudo-inverse away from singular ``A`` and finite (slightly shrunk) at singularities.
    """
    if A.shape[-2] == 0:
        return A.new_zeros(*A.shape[:-2], A.shape[-1], A.shape[-1])
    G = A @ A.transpose(-1, -2)
    tr = G.diagonal(dim1=-2, dim2=-1).sum(-1)
    eye = torch.eye(G.shape[-1], dtype=A.dtype, device=A.device)
    # A = 0 has P = 0: any positive shift gives that exactly (and keeps G invertible).
    d = rcond * tr
    delta = torch.where(d > torch.finfo(A.dtype).tiny, d, torch.ones_like(tr))
    G = G + delta[..., None, None] * eye
    if torch.compiler.is_exporting():  # compiled programs run torch.linalg through a slow fallback
        return A.transpose(-1, -2) @ _spd_solve_unrolled(G, A)
    return A.transpose(-1, -2) @ linear_solve(G, A)


def _spd_solve_unrolled(G: Tensor, B: Tensor) -> Tensor:
    """``G^{-1} B`` for symmetric positive definite ``G (..., S, S)`` by a Cholesky
    factorisation written out in elementwise operations (``S`` is small: the rank)."""
    S = G.shape[-1]
    L: list[list] = [[None] * S for _ in range(S)]
    for j in range(S):
        d = G[..., j, j] - sum((L[j][k] ** 2 for k in range(j)), torch.zeros_like(G[..., 0, 0]))
        L[j][j] = d.sqrt()
        for i in range(j + 1, S):
            off = G[..., i, j] - sum((L[i][k] * L[j][k] for k in range(j)), torch.zeros_like(d))
            L[i][j] = off / L[j][j]
    y: list = [None] * S  # L y = B, then L^T x = y, row by row
    for i in range(S):
        acc = B[..., i, :] - sum(
            (L[i][k][..., None] * y[k] for k in range(i)), torch.zeros_like(B[..., 0, :])
        )
        y[i] = acc / L[i][i][..., None]
    x: list = [None] * S
    for i in reversed(range(S)):
        acc = y[i] - sum((L[k][i][..., None] * x[k] for k in range(i + 1, S)), torch.zeros_like(y[i]))
        x[i] = acc / L[i][i][..., None]
    return torch.stack(x, -2)


def null_space_projector(A: Tensor, rtol: float | None = None) -> Tensor:
    """Eq. (3): ``N = I - A^+ A`` with the Moore–Penrose pseudo-inverse.

    Args:
        A: ``(..., S, Q)`` constraint matrices (``S = 0`` gives ``N = I``).
        rtol: relative singular-value cut-off of the pseudo-inverse (default: PyTorch's,
            ``eps * max(S, Q)``); singular values below ``rtol * sigma_max`` are dropped, so
            ``N`` is an exact projector at rank-deficient ``A`` too.

    Returns:
        ``(..., Q, Q)``. The learnt models use the smooth :func:`row_space_projector` instead
        (differentiable and finite where rows become parallel during a fit).
    """
    if not isinstance(A, Tensor):
        raise TypeError(f"A must be a torch.Tensor, got {type(A).__name__}")
    if not A.is_floating_point():
        raise TypeError(f"A must be a real floating-point tensor, got dtype {A.dtype}")
    if A.ndim < 2:
        raise ValueError(f"A must have shape (..., S, Q), got {tuple(A.shape)}")
    eye = torch.eye(A.shape[-1], dtype=A.dtype, device=A.device)
    pinv = torch.linalg.pinv(A) if rtol is None else torch.linalg.pinv(A, rtol=rtol)
    return eye - pinv @ A


def eq8(U_ns: Tensor, N: Tensor) -> Tensor:
    """Eq. (8): ``sum_n ||u_ns_n - N_n u_ns_n||^2``."""
    return (U_ns - mv(N, U_ns)).square().sum((-1, -2))


def eq9(U_ts: Tensor, N: Tensor) -> Tensor:
    """Eq. (9): ``sum_n ||N_n u_ts_n||^2``."""
    return mv(N, U_ts).square().sum((-1, -2))


def eq10(U_ns: Tensor, U_ts: Tensor, N: Tensor) -> Tensor:
    """Eq. (10), the combined objective: ``eq8 + eq9``. It selects the rank (§III-C)."""
    return eq8(U_ns, N) + eq9(U_ts, N)


def eq12(U_ns: Tensor, Lam: Tensor, Phi: Tensor) -> Tensor:
    """Eq. (12): ``sum_n u_ns^T (Lam Phi_n)^+ (Lam Phi_n) u_ns`` for a selection
    ``Lam (..., N, S, R)`` of candidate rows ``Phi (..., N, R, Q)``."""
    P = row_space_projector(Lam @ Phi)
    return torch.einsum("...ni,...nij,...nj->...", U_ns, P, U_ns)
