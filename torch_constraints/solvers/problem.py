"""The least-squares problem every model of the paper poses, and what a solve reports.

Every model has the form ``z_n = W^T beta(x_n)`` (``W (B, M, K)``) followed by a per-point
non-linear residual ``r_n(z_n) in R^L``: eq. (6) with ``z = u_ns`` (``L = 1``), eq. (8)/(10)/(12)
with ``z = theta`` the angles of a constraint row. The Jacobian of the stacked residuals is
``J[(n,l),(m,k)] = beta_nm dr_nl/dz_nk`` and its Gauss–Newton matrix
``J^T J = sum_n beta_n beta_n^T (x) G_n^T G_n`` (``G_n = dr_n/dz_n``, ``L x K``) is assembled in
chunks of points without ever forming ``J``: memory is ``O(B M^2 K^2)`` plus one chunk.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import Protocol

import torch
from torch import Tensor

__all__ = ["BasisLeastSquares", "PointResidual", "SolveInfo", "one_chunk"]

_CHUNK_BYTES = 256 * 2**20  # per-chunk budget for the (points x basis) intermediates
_BLOCK_BYTES = 2 * 2**20  # Jacobian rows of a block of problems: small enough to stay in cache


class PointResidual(Protocol):
    """Per-point residual ``r(z, sl) -> (B, n, L)`` for the points ``sl`` of every problem."""

    def __call__(self, z: Tensor, sl: slice) -> Tensor: ...

    def subset(self, idx: Tensor) -> PointResidual: ...


@dataclass
class BasisLeastSquares:
    """``min_W 0.5 sum_n w_n ||r_n(W^T beta_n)||^2 + 0.5 ridge ||C W||^2`` for ``B`` problems.

    Attributes:
        beta: features ``(B, N, M)``.
        residual: a :class:`PointResidual`.
        K: dimension of ``z``.
        weight: optional point weights ``(B, N)`` (0/1 masks select a training split).
        ridge: ``(B,)`` or scalar weight of the penalty; ``C`` removes the mean over basis
            functions when ``ridge_to_mean`` (a penalty towards a *constant* model, since the
            normalised basis sums to one), else ``C = I`` (plain ridge).
    """

    beta: Tensor
    residual: PointResidual
    K: int
    weight: Tensor | None = None
    ridge: Tensor | float = 0.0
    ridge_to_mean: bool = True

    @property
    def B(self) -> int:
        return self.beta.shape[0]

    @property
    def M(self) -> int:
        return self.beta.shape[-1]

    def _chunks(self):
        B, N, M = self.beta.shape
        n = _chunk_points(B, N, M, self.K)
        for s in range(0, N, n):
            yield slice(s, min(N, s + n))

    @property
    def _no_ridge(self) -> bool:
        """A plain zero ridge: the penalty terms are skipped (adding zeros changes nothing)."""
        return not isinstance(self.ridge, Tensor) and self.ridge == 0

    def _penalty(self, W: Tensor) -> tuple[Tensor, Tensor]:
        """Returns ``C W`` and the ridge weights ``(B,)``."""
        ridge = torch.as_tensor(self.ridge, dtype=W.dtype, device=W.device).expand(self.B)
        CW = W - W.mean(1, keepdim=True) if self.ridge_to_mean else W
        return CW, ridge

    def cost(self, W: Tensor) -> Tensor:
        """Objective ``(B,)`` at ``W (B, M, K)`` (differentiable)."""
        total = W.new_zeros(self.B)
        for sl in self._chunks():
            r = self._weighted(self.residual(self.beta[:, sl] @ W, sl), sl)
            total = total + 0.5 * r.square().sum((-1, -2))
        if self._no_ridge:
            return total
        CW, ridge = self._penalty(W)
        return total + 0.5 * ridge * CW.square().sum((-1, -2))

    @functools.cached_property
    def _root_weight(self) -> Tensor:
        """``sqrt(weight)``, taken once per problem, not per linearisation."""
        return self.weight.sqrt()

    def _sqrt_weight(self, sl: slice) -> Tensor:
        return self._root_weight[:, sl]

    def _weighted(self, r: Tensor, sl: slice) -> Tensor:
        if self.weight is None:
            return r
        return r * self._sqrt_weight(sl)[..., None]

    def linearize(self, W: Tensor, out: Tensor | None = None) -> tuple[Tensor, Tensor, Tensor]:
        """Cost ``(B,)``, gradient ``(B, M*K)`` and Gauss–Newton matrix ``(B, M*K, M*K)``,
        written into ``out`` (a contiguous ``(B, M*K, M*K)`` array) when given."""
        B, M, K = self.B, self.M, self.K
        cost = W.new_zeros(B)
        g = W.new_zeros(B, M, K)
        chunks = list(self._chunks())
        if out is None:
            out = W.new_empty(B, M * K, M * K)
        H = out.view(B, M, K, M, K)
        if len(chunks) > 1:  # one chunk (the usual case): J^T J is written into H, not added
            H.zero_()
        with torch.no_grad():
            for sl in chunks:
                beta = self.beta[:, sl]
                z = beta @ W  # (B, n, K)
                r, G = self._point_jacobian(z, sl)
                r, G = self._weighted(r, sl), self._weighted_jac(G, sl)
                cost += 0.5 * r.square().sum((-1, -2))
                L = G.shape[-2]
                # sum_l r_l G_lk; one term (eq. 6): a product, not one 1x1 matmul per point
                rG = r * G[..., 0, :] if L == 1 else (r[..., None, :] @ G).squeeze(-2)
                g += beta.transpose(1, 2) @ rG
                if L <= K:
                    # Form the chunk's Jacobian rows (L*M*K per point) and take J^T J.
                    _add_gauss_newton(H.view(B, M * K, M * K), beta, G, add=len(chunks) > 1)
                else:
                    if len(chunks) == 1:
                        H.zero_()
                    # Cheaper when L > K: sum_n beta_n beta_n^T (x) G_n^T G_n (M*K*K per point).
                    GtG = G.transpose(-1, -2) @ G
                    T = (beta[..., :, None, None] * GtG[..., None, :, :]).flatten(2)
                    H += (T.transpose(1, 2) @ beta).view(B, M, K, K, M).permute(0, 1, 2, 4, 3)
        H = H.reshape(B, M * K, M * K)
        if self._no_ridge:
            return cost, g.reshape(B, M * K), H
        CW, ridge = self._penalty(W)
        cost = cost + 0.5 * ridge * CW.square().sum((-1, -2))
        g = g + ridge[:, None, None] * CW
        Cm = torch.eye(M, dtype=W.dtype, device=W.device)
        if self.ridge_to_mean:
            Cm = Cm - 1.0 / M
        H = H + ridge[:, None, None] * torch.kron(Cm, torch.eye(K, dtype=W.dtype, device=W.device))
        return cost, g.reshape(B, M * K), H

    def _point_jacobian(self, z: Tensor, sl: slice) -> tuple[Tensor, Tensor]:
        """Residuals ``(B, n, L)`` and ``G = dr/dz (B, n, L, K)``: analytic when the residual
        provides ``linearize``, else by ``K`` forward-mode products (``r_n`` depends on ``z_n``
        only, so one tangent per coordinate of ``z`` gives a column of every ``G_n``)."""
        lin = getattr(self.residual, "linearize", None)
        if lin is not None:
            return lin(z, sl)
        if self.K == 0:
            r = self.residual(z, sl)
            return r, r.new_zeros(*r.shape, 0)
        eye = torch.eye(self.K, dtype=z.dtype, device=z.device)
        cols = []
        for k in range(self.K):
            r, dr = torch.func.jvp(lambda zz: self.residual(zz, sl), (z,), (eye[k].expand_as(z),))
            cols.append(dr)
        return r, torch.stack(cols, dim=-1)

    def _weighted_jac(self, G: Tensor, sl: slice) -> Tensor:
        if self.weight is None:
            return G
        return G * self._sqrt_weight(sl)[..., None, None]

    def subset(self, idx: Tensor) -> BasisLeastSquares:
        """The problems ``idx`` alone (used to run LBFGS one problem at a time)."""
        ridge = self.ridge
        if isinstance(ridge, Tensor) and ridge.ndim > 0:
            ridge = ridge[idx]
        return BasisLeastSquares(
            self.beta[idx],
            self.residual.subset(idx),
            self.K,
            None if self.weight is None else self.weight[idx],
            ridge,
            self.ridge_to_mean,
        )


def _chunk_points(B: int, N: int, M: int, K: int, L_guess: int = 8) -> int:
    """Points per chunk of :meth:`BasisLeastSquares.linearize` for ``B`` problems."""
    per_point = B * M * K * K * 8 + B * L_guess * K * 8
    return max(1, min(N, _CHUNK_BYTES // max(per_point, 1)))


def one_chunk(B: int, N: int, M: int, K: int) -> bool:
    """Whether ``B`` problems of ``N`` points, ``M`` basis functions and ``K`` outputs are
    linearised in one chunk of points (then a batch of them sums in the same order as each)."""
    return _chunk_points(B, N, M, K) >= N


def _add_gauss_newton(H: Tensor, beta: Tensor, G: Tensor, add: bool = True) -> None:
    """``H += J^T J`` (``H = J^T J`` unless ``add``) per problem, for the Jacobian rows
    ``J[b, (n, l), (m, k)] = beta[b, n, m] G[b, n, l, k]``.

    ``J`` is formed a block of problems at a time (about :data:`_BLOCK_BYTES`), one strided
    product per ``(l, k)``: the same products and sums as one broadcast over all problems, but
    the block stays in cache and its buffer is reused instead of page-faulting a fresh array of
    the whole batch each call (design notes, "LM work arrays and Gauss–Newton assembly").
    """
    B, n, M = beta.shape
    L, K = G.shape[-2:]
    small = B * n * L * M * K * beta.element_size() <= _BLOCK_BYTES
    if L * K > 16 or small:  # many products per point, or few problems: one broadcast
        _gram(H, (G[..., :, None, :] * beta[..., None, :, None]).reshape(B, n * L, M * K), add)
        return
    bs = max(1, min(B, _BLOCK_BYTES // max(1, n * L * M * K * beta.element_size())))
    buf = beta.new_empty(bs, n, L, M, K)
    for s in range(0, B, bs):
        e = min(B, s + bs)
        J = buf[: e - s]
        for l in range(L):
            for k in range(K):
                torch.mul(beta[s:e], G[s:e, :, l, k, None], out=J[:, :, l, :, k])
        _gram(H[s:e], J.view(e - s, n * L, M * K), add)


def _gram(H: Tensor, J: Tensor, add: bool) -> None:
    """``H += J^T J`` if ``add``, else ``H = J^T J`` written in place."""
    if add:
        H += J.transpose(1, 2) @ J
    else:
        torch.bmm(J.transpose(1, 2), J, out=H)


@dataclass
class SolveInfo:
    """What a solve did, per problem: final ``cost (B,)``, ``iterations (B,)``, ``converged
    (B,)`` and the cost history ``(iters+1, B)`` (for logging)."""

    cost: Tensor
    iterations: Tensor
    converged: Tensor
    history: list[Tensor] = field(default_factory=list)
