"""The per-point residuals that learning minimises: eq. (6) for ``u_ns`` and one constraint
row by eq. (8), (12) or (10), each with its closed-form Jacobian for the solvers
(:class:`~torch_constraints.solvers.BasisLeastSquares`)."""

from __future__ import annotations

import torch
from torch import Tensor

from .._ops import linear_solve, mv, sum_last
from ..objectives import eq6_residual, row_space_projector
from ..spherical import append_row, append_unit, unit_and_jacobian

__all__ = ["NullSpaceResidual", "RowResidual", "project"]


def project(Lam: Tensor, v: Tensor) -> Tensor:
    """``Lam^T Lam v`` per point (``A^+ A v`` for orthonormal rows ``Lam (..., s, R)``).

    One row (``s = 1``, the usual first row), ``R <= 4``: ``lam (lam . v)`` by products and
    sequential adds, the matmuls' value to the bit (tested) and cheaper than two batched
    ``1 x R`` products per point (design notes, "sum_last / one-row projections")."""
    if Lam.shape[-2] == 1 and Lam.shape[-1] <= 4:
        lam = Lam[..., 0, :]
        return sum_last(lam * v, keepdim=True) * lam
    return ((Lam @ v[..., None]).transpose(-1, -2) @ Lam).squeeze(-2)


class NullSpaceResidual:
    """Eq. (6) per point, ``r_n = (u_ns.u - ||u_ns||^2)/||u_ns||`` for targets ``U (B, N, Q)``."""

    def __init__(self, U: Tensor, eps: float = 1e-9):
        self.U, self.eps = U, eps

    def __call__(self, z: Tensor, sl: slice) -> Tensor:
        return eq6_residual(z, self.U[:, sl], self.eps)[..., None]

    def linearize(self, z: Tensor, sl: slice) -> tuple[Tensor, Tensor]:
        """Residual ``(B, n, 1)`` and its analytic Jacobian ``dr/dz (B, n, 1, Q)``."""
        u = self.U[:, sl]
        sq = sum_last(z.square(), keepdim=True)
        s = (sq + self.eps**2).sqrt()
        num = sum_last(z * u, keepdim=True) - sq
        r = num / s
        G = (u - 2 * z) / s - (r / s.square()) * z
        return r, G[..., None, :]

    def subset(self, idx: Tensor) -> NullSpaceResidual:
        return NullSpaceResidual(self.U[idx], self.eps)


class RowResidual:
    """Per-point residual for one new constraint row given the earlier ones.

    The row is ``lambda_n = unit(P_perp,n a(theta_n))``: the eq. (13) vector of the angles
    ``theta_n``, projected onto the orthogonal complement of the earlier rows ``prev (B, N,
    s-1, R)`` — orthonormal by construction. The constraint is ``A = Lam`` (Alg. 2) or
    ``A = Lam Phi`` (Alg. 1, ``Phi (B, N, R, Q)``) and ``P = A^+ A``. Residuals:

    * ``"eq8"`` / ``"eq12"``: ``P u_ns`` — eq. (8) (eq. (12) when ``Phi`` is given);
    * ``"eq10"``: ``[P u_ns, (I - P) u_ts]`` — eq. (10).
    """

    def __init__(
        self,
        prev: Tensor,
        U_ns: Tensor,
        U_ts: Tensor,
        Phi: Tensor | None = None,
        objective: str = "eq10",
    ):
        self.prev, self.U_ns, self.U_ts, self.Phi, self.objective = prev, U_ns, U_ts, Phi, objective
        self._pp: tuple | None = None  # (chunk, Pp) of the last chunk linearised

    def rows(self, z: Tensor, sl: slice) -> Tensor:
        """All rows ``(B, n, s, R)`` at the points ``sl`` for angles ``z (B, n, R-1)``."""
        return append_row(self.prev[:, sl], z)

    def __call__(self, z: Tensor, sl: slice) -> Tensor:
        Lam = self.rows(z, sl)
        ns, ts = self.U_ns[:, sl], self.U_ts[:, sl]
        if self.Phi is None:
            # Orthonormal rows: A^+ A v = Lam^T Lam v.
            Pns = project(Lam, ns)
            Pts = project(Lam, ts)
        else:
            P = row_space_projector(Lam @ self.Phi[:, sl])
            Pns = mv(P, ns)
            Pts = mv(P, ts)
        if self.objective == "eq10":
            return torch.cat([Pns, ts - Pts], dim=-1)
        return Pns

    @property
    def linearize(self):
        """Closed-form ``(r, dr/dtheta)`` of the residual (Alg. 2, and Alg. 1 with ``Phi``)."""
        return self._linearize if self.Phi is None else self._linearize_features

    def _complement(self, prev: Tensor, sl: slice) -> Tensor:
        """``Pp = I - prev^T prev (B, n, R, R)`` at the points ``sl``: fixed during a solve, so
        kept for the chunk last asked for (one chunk: computed once per solve)."""
        key = (sl.start, sl.stop, sl.step)
        if self._pp is None or self._pp[0] != key:
            R = prev.shape[-1]
            eye = torch.eye(R, dtype=prev.dtype, device=prev.device)
            self._pp = (key, eye - prev.transpose(-1, -2) @ prev)
        return self._pp[1]

    def _rows_and_dlam(self, prev: Tensor, z: Tensor, sl: slice) -> tuple[Tensor, Tensor]:
        """All rows ``Lam (B, n, s, R)`` (as :meth:`rows`) and ``d lam / d theta (B, n, R, K)``
        of the new one: ``lam = p/|p|``, ``p = Pp a(theta)``, so
        ``d lam = (Pp - lam lam^T) (da/dtheta) / |p|`` (one evaluation of eq. 13 for both)."""
        a, Ja = unit_and_jacobian(z)
        Lam = append_unit(prev, a)
        lam = Lam[..., -1, :]
        Pp = self._complement(prev, sl)
        p_norm = torch.linalg.vector_norm(mv(Pp, a), dim=-1).clamp_min(torch.finfo(z.dtype).eps)
        dlam = (Pp - lam[..., :, None] * lam[..., None, :]) @ Ja
        return Lam, dlam / p_norm[..., None, None]

    def _linearize_features(self, z: Tensor, sl: slice) -> tuple[Tensor, Tensor]:
        """Alg. 1: ``P = A^+ A`` with ``A = Lam Phi``; only the last row ``lam_s`` of ``Lam``
        moves, ``dA = e_s w^T`` with ``w = Phi^T d lam``, so for full-row-rank ``A``
        ``dP v = (I - P) w (A^+T v)_s + A^+ e_s w^T (I - P) v``."""
        prev, ns, ts, Phi = self.prev[:, sl], self.U_ns[:, sl], self.U_ts[:, sl], self.Phi[:, sl]
        R = prev.shape[-1]
        K = z.shape[-1]
        determined = prev.shape[-2] == R - 1
        if determined:
            Lam = append_row(prev, z)
        else:
            Lam, dlam = self._rows_and_dlam(prev, z, sl)
        A = Lam @ Phi  # (B, n, s, Q)
        G = A @ A.transpose(-1, -2)
        tr = G.diagonal(dim1=-2, dim2=-1).sum(-1)
        d = 1e-10 * tr  # the shift of row_space_projector
        d = torch.where(d > torch.finfo(A.dtype).tiny, d, torch.ones_like(tr))
        G = G + d[..., None, None] * torch.eye(G.shape[-1], dtype=A.dtype, device=A.device)
        Ginv_A = linear_solve(G, A)  # (B, n, s, Q) = A^+T
        P = A.transpose(-1, -2) @ Ginv_A
        Pns = mv(P, ns)
        Pts = mv(P, ts)
        r = torch.cat([Pns, ts - Pts], -1) if self.objective == "eq10" else Pns
        if determined:
            return r, r.new_zeros(*r.shape, K)
        Wk = Phi.transpose(-1, -2) @ dlam  # (B, n, Q, K)
        pinv_es = Ginv_A[..., -1, :]  # A^+ e_s, (B, n, Q)
        PW = P @ Wk

        def d_proj(v, Pv):  # d(P v)/d theta, (B, n, Q, K)
            c = (Ginv_A[..., -1:, :] @ v[..., None])[..., 0, 0]  # (A^+T v)_s
            return (Wk - PW) * c[..., None, None] + pinv_es[..., :, None] * ((v - Pv)[..., None, :] @ Wk)

        Gm = d_proj(ns, Pns)
        if self.objective == "eq10":
            Gm = torch.cat([Gm, -d_proj(ts, Pts)], -2)
        return r, Gm

    def _linearize(self, z: Tensor, sl: slice) -> tuple[Tensor, Tensor]:
        prev, ns, ts = self.prev[:, sl], self.U_ns[:, sl], self.U_ts[:, sl]
        R = prev.shape[-1]
        K = z.shape[-1]
        determined = prev.shape[-2] == R - 1  # the last row: no dependence on theta
        if determined:
            Lam = append_row(prev, z)
        else:
            Lam, dlam = self._rows_and_dlam(prev, z, sl)  # dlam (B, n, R, K)
        lam = Lam[..., -1, :]
        Pns = project(Lam, ns)
        Pts = project(Lam, ts)
        r = torch.cat([Pns, ts - Pts], -1) if self.objective == "eq10" else Pns
        if determined:
            return r, r.new_zeros(*r.shape, K)

        def d_proj(v):  # d (lam (lam . v)) / d theta, (B, n, R, K)
            lv = sum_last(lam * v)
            return dlam * lv[..., None, None] + lam[..., :, None] * (v[..., None, :] @ dlam)

        G = d_proj(ns)
        if self.objective == "eq10":
            G = torch.cat([G, -d_proj(ts)], -2)
        return r, G

    def subset(self, idx: Tensor) -> RowResidual:
        return RowResidual(
            self.prev[idx],
            self.U_ns[idx],
            self.U_ts[idx],
            None if self.Phi is None else self.Phi[idx],
            self.objective,
        )
