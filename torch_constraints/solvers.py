"""Batched least-squares solvers for models that are linear in an RBF basis.

Every model of the paper has the form ``z_n = W^T beta(x_n)`` (``W (B, M, K)``) followed by a
per-point non-linear residual ``r_n(z_n) in R^L``: eq. (6) with ``z = u_ns`` (``L = 1``),
eq. (8)/(10)/(12) with ``z = theta`` the angles of a constraint row. The Jacobian of the stacked
residuals is therefore ``J[(n,l),(m,k)] = beta_nm dr_nl/dz_nk``, and its Gauss–Newton matrix
``J^T J = sum_n beta_n beta_n^T (x) G_n^T G_n`` (``G_n = dr_n/dz_n``, ``L x K``) is assembled in
chunks of points without ever forming ``J``: memory is ``O(B M^2 K^2)`` plus one chunk.

Two solvers share this problem description:

* :func:`levenberg_marquardt` — the paper's optimiser, batched: every problem keeps its own
  damping, step acceptance and convergence test (Nielsen's damping update with Marquardt's
  diagonal scaling, as in MINPACK).
* :func:`lbfgs` — ``torch.optim.LBFGS`` with a strong-Wolfe line search, run per problem (one
  shared line search over a sum of problems would couple them), with the objective rescaled
  between rounds so that torch's absolute curvature threshold (``y^T s > 1e-10``) does not stall
  it near convergence.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import torch
from torch import Tensor

__all__ = ["BasisLeastSquares", "SolveInfo", "levenberg_marquardt", "lbfgs", "solve", "SOLVERS"]

SOLVERS = ("lm", "lbfgs")
_CHUNK_BYTES = 256 * 2**20  # per-chunk budget for the (points x basis) intermediates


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

    def _chunks(self, L_guess: int = 8):
        B, N, M = self.beta.shape
        per_point = B * M * self.K * self.K * 8 + B * L_guess * self.K * 8
        n = max(1, min(N, _CHUNK_BYTES // max(per_point, 1)))
        for s in range(0, N, n):
            yield slice(s, min(N, s + n))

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
        CW, ridge = self._penalty(W)
        return total + 0.5 * ridge * CW.square().sum((-1, -2))

    def _weighted(self, r: Tensor, sl: slice) -> Tensor:
        if self.weight is None:
            return r
        return r * self.weight[:, sl, None].sqrt()

    def linearize(self, W: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Cost ``(B,)``, gradient ``(B, M*K)`` and Gauss–Newton matrix ``(B, M*K, M*K)``."""
        B, M, K = self.B, self.M, self.K
        cost = W.new_zeros(B)
        g = W.new_zeros(B, M, K)
        H = W.new_zeros(B, M, K, K, M)
        eye = torch.eye(K, dtype=W.dtype, device=W.device)
        with torch.no_grad():
            for sl in self._chunks():
                beta = self.beta[:, sl]
                z = beta @ W  # (B, n, K)
                # G = dr/dz by K forward-mode products: r_n depends on z_n only.
                cols = []
                r = None
                for k in range(K):
                    t = eye[k].expand_as(z)
                    r, dr = torch.func.jvp(lambda zz, sl=sl: self.residual(zz, sl), (z,), (t,))
                    cols.append(dr)
                if r is None:  # K == 0: nothing to fit
                    r = self.residual(z, sl)
                    G = r.new_zeros(*r.shape, 0)
                else:
                    G = torch.stack(cols, dim=-1)  # (B, n, L, K)
                r, G = self._weighted(r, sl), self._weighted_jac(G, sl)
                cost += 0.5 * r.square().sum((-1, -2))
                g += torch.einsum("bnm,bnk->bmk", beta, torch.einsum("bnlk,bnl->bnk", G, r))
                GtG = torch.einsum("bnlk,bnlj->bnkj", G, G)  # (B, n, K, K)
                T = (beta[..., :, None, None] * GtG[..., None, :, :]).flatten(2)  # (B, n, M*K*K)
                H += (T.transpose(1, 2) @ beta).view(B, M, K, K, M)
        H = H.permute(0, 1, 2, 4, 3).reshape(B, M * K, M * K)
        CW, ridge = self._penalty(W)
        cost = cost + 0.5 * ridge * CW.square().sum((-1, -2))
        g = g + ridge[:, None, None] * CW
        Cm = torch.eye(M, dtype=W.dtype, device=W.device)
        if self.ridge_to_mean:
            Cm = Cm - 1.0 / M
        H = H + ridge[:, None, None] * torch.kron(Cm, eye)
        return cost, g.reshape(B, M * K), H

    def _weighted_jac(self, G: Tensor, sl: slice) -> Tensor:
        if self.weight is None:
            return G
        return G * self.weight[:, sl, None, None].sqrt()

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


@dataclass
class SolveInfo:
    """What a solve did, per problem: final ``cost (B,)``, ``iterations (B,)``, ``converged
    (B,)`` and the cost history ``(iters+1, B)`` (for logging)."""

    cost: Tensor
    iterations: Tensor
    converged: Tensor
    history: list[Tensor] = field(default_factory=list)


def levenberg_marquardt(
    problem: BasisLeastSquares,
    W0: Tensor,
    max_iter: int = 100,
    ftol: float = 1e-12,
    xtol: float = 1e-12,
    gtol: float = 1e-14,
) -> tuple[Tensor, SolveInfo]:
    """Batched Levenberg–Marquardt on ``problem`` from ``W0 (B, M, K)``.

    Each problem has its own damping ``mu`` (Nielsen's update: shrink by
    ``max(1/3, 1 - (2 rho - 1)^3)`` on success, grow geometrically on failure), its own
    Marquardt scaling ``D = max_k diag(J^T J)_k`` over the iterations, and stops on its own when
    the actual and predicted relative reductions fall below ``ftol``, the step below ``xtol``,
    or the gradient below ``gtol``. Failed Cholesky factorisations raise the damping instead of
    raising an error. The loop is bounded by ``max_iter``.
    """
    B, M, K = W0.shape
    D = M * K
    w = W0.reshape(B, D).clone()
    if D == 0:
        cost = problem.cost(W0)
        return W0.clone(), SolveInfo(cost, torch.zeros(B, dtype=torch.long), torch.ones(B, dtype=torch.bool), [cost])
    cost, g, H = problem.linearize(w.view(B, M, K))
    scale = H.diagonal(dim1=-2, dim2=-1).clamp_min(torch.finfo(w.dtype).tiny)
    scale = torch.maximum(scale, 1e-12 * scale.amax(-1, keepdim=True))
    mu = 1e-3 * torch.ones(B, dtype=w.dtype, device=w.device)
    nu = torch.full_like(mu, 2.0)
    active = torch.isfinite(cost)
    converged = torch.zeros(B, dtype=torch.bool, device=w.device)
    iters = torch.zeros(B, dtype=torch.long, device=w.device)
    history = [cost.clone()]
    tiny_cost = cost.clamp_min(0) * 1e-30
    for _ in range(max_iter):
        if not bool(active.any()):
            break
        A = H + torch.diag_embed(mu[:, None] * scale)
        Lc, info = torch.linalg.cholesky_ex(A)
        ok = info == 0
        step = torch.cholesky_solve(-g[..., None], Lc).squeeze(-1)
        step = torch.where(ok[:, None] & active[:, None], step, torch.zeros_like(step))
        step = torch.nan_to_num(step, nan=0.0, posinf=0.0, neginf=0.0)
        w_new = w + step
        cost_new, g_new, H_new = problem.linearize(w_new.view(B, M, K))
        pred = 0.5 * (step * (mu[:, None] * scale * step - g)).sum(-1)
        actual = cost - cost_new
        rho = actual / pred.clamp_min(torch.finfo(w.dtype).tiny)
        accept = active & ok & torch.isfinite(cost_new) & (actual > 0) & (pred > 0)
        iters += active.long()
        # Per-problem updates.
        w = torch.where(accept[:, None], w_new, w)
        old_cost = cost
        cost = torch.where(accept, cost_new, cost)
        g = torch.where(accept[:, None], g_new, g)
        H = torch.where(accept[:, None, None], H_new, H)
        scale = torch.where(
            accept[:, None], torch.maximum(scale, H_new.diagonal(dim1=-2, dim2=-1)), scale
        )
        shrink = torch.clamp(1 - (2 * rho - 1) ** 3, min=1.0 / 3.0)
        mu = torch.where(accept, mu * shrink, torch.where(active, mu * nu, mu))
        nu = torch.where(accept, torch.full_like(nu, 2.0), torch.where(active, nu * 2, nu))
        small_red = accept & (actual <= ftol * old_cost) & (pred <= ftol * old_cost)
        small_step = active & (step.norm(dim=-1) <= xtol * (w.norm(dim=-1) + xtol))
        small_grad = active & (g.abs().amax(-1) <= gtol * (1 + cost))
        exact = active & (cost <= tiny_cost)
        stuck = active & (mu > 1e30)
        done = small_red | small_step | small_grad | exact | stuck
        converged |= done & ~stuck
        active &= ~done
        history.append(cost.clone())
    return w.view(B, M, K), SolveInfo(cost, iters, converged, history)


def lbfgs(
    problem: BasisLeastSquares,
    W0: Tensor,
    max_iter: int = 100,
    rounds: int = 4,
    ftol: float = 1e-12,
) -> tuple[Tensor, SolveInfo]:
    """``torch.optim.LBFGS`` (strong Wolfe), one problem at a time.

    Each round restarts LBFGS on the objective divided by its current value, so curvature pairs
    keep ``y^T s`` above torch's absolute threshold; at most ``rounds * max_iter`` iterations.
    """
    B = W0.shape[0]
    out = W0.clone()
    costs, iters = [], []
    history: list[list[float]] = []
    for b in range(B):
        sub = problem.subset(torch.tensor([b], device=W0.device))
        W = W0[b : b + 1].clone().requires_grad_(True)
        n_it = 0
        hist = []
        with torch.no_grad():
            c_prev = float(sub.cost(W))
        hist.append(c_prev)
        for _ in range(rounds):
            if not math.isfinite(c_prev) or c_prev <= 0:
                break
            scale = 1.0 / c_prev
            opt = torch.optim.LBFGS(
                [W],
                lr=1.0,
                max_iter=max_iter,
                tolerance_grad=1e-12,
                tolerance_change=1e-14,
                history_size=20,
                line_search_fn="strong_wolfe",
            )

            def closure(sub=sub, W=W, scale=scale):
                opt.zero_grad()
                loss = sub.cost(W).sum() * scale
                loss.backward()
                return loss

            opt.step(closure)
            n_it += opt.state[opt._params[0]].get("n_iter", 0)
            with torch.no_grad():
                c = float(sub.cost(W))
            hist.append(c)
            if not math.isfinite(c):
                break
            rel = (c_prev - c) / max(c_prev, 1e-300)
            c_prev = min(c, c_prev)
            if rel <= ftol:
                break
        out[b] = W.detach()[0]
        costs.append(c_prev)
        iters.append(n_it)
        history.append(hist)
    cost = torch.tensor(costs, dtype=W0.dtype, device=W0.device)
    conv = torch.isfinite(cost)
    return out, SolveInfo(cost, torch.tensor(iters), conv, [cost])


def solve(problem: BasisLeastSquares, W0: Tensor, solver: str = "lm", **kw) -> tuple[Tensor, SolveInfo]:
    """Dispatch to :func:`levenberg_marquardt` (``"lm"``) or :func:`lbfgs` (``"lbfgs"``)."""
    if solver == "lm":
        return levenberg_marquardt(problem, W0, **kw)
    if solver == "lbfgs":
        return lbfgs(problem, W0, **kw)
    raise ValueError(f"solver must be one of {SOLVERS}, got {solver!r}")
