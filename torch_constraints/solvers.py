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

import functools
import math
from dataclasses import dataclass, field
from typing import Protocol

import torch
from torch import Tensor

__all__ = ["BasisLeastSquares", "SolveInfo", "levenberg_marquardt", "lbfgs", "solve", "SOLVERS"]

SOLVERS = ("lm", "lbfgs")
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
                # sum_l r_l G_lk; one term (eq. 6): a product, not 360 000 1x1 matmuls (3 -> 1 ms)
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
    the block stays in cache and its buffer is reused instead of page-faulting a fresh 100 MB
    array each call (measured on Table I's step 1: 41 -> 16 ms per call, most of step 1).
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


def levenberg_marquardt(
    problem: BasisLeastSquares,
    W0: Tensor,
    max_iter: int = 100,
    ftol: float = 1e-10,
    xtol: float = 1e-10,
    gtol: float = 1e-14,
    progress: str | None = None,
) -> tuple[Tensor, SolveInfo]:
    """Batched Levenberg–Marquardt on ``problem`` from ``W0 (B, M, K)``.

    Each problem has its own damping ``mu`` (Nielsen's update: shrink by
    ``max(1/3, 1 - (2 rho - 1)^3)`` on success, grow geometrically on failure), its own
    Marquardt scaling ``D = max_k diag(J^T J)_k`` over the iterations, and stops on its own when
    the actual and predicted relative reductions fall below ``ftol``, the step below ``xtol``,
    or the gradient below ``gtol``. Failed Cholesky factorisations raise the damping instead of
    raising an error. The loop is bounded by ``max_iter``. ``progress``: the description of a
    tqdm bar over the iterations (``None``: no bar).
    """
    B, M, K = W0.shape
    D = M * K
    w = W0.reshape(B, D).clone()
    if D == 0:
        cost = problem.cost(W0)
        done = torch.ones(B, dtype=torch.bool, device=W0.device)
        return W0.clone(), SolveInfo(cost, torch.zeros(B, dtype=torch.long), done, [cost])
    cost, g, H = problem.linearize(w.view(B, M, K))
    tiny = torch.finfo(w.dtype).tiny
    scale = H.diagonal(dim1=-2, dim2=-1).clamp_min(tiny)
    scale = torch.maximum(scale, 1e-12 * scale.amax(-1, keepdim=True))
    mu = torch.full_like(cost, 1e-3)
    nu = torch.full_like(cost, 2.0)
    converged = torch.zeros(B, dtype=torch.bool, device=w.device)
    iters = torch.zeros(B, dtype=torch.long, device=w.device)
    history = [cost.clone()]
    floor = cost.clamp_min(0) * 1e-30
    # The iteration state lives on a working set of problems (``pos``: their indices, ``None``:
    # all); ``live`` marks its members still iterating. A problem's result goes to ``w`` and
    # ``cost`` when it stops; the working set shrinks to the live members only once a fifth of
    # it has stopped (a gather costs about a third of an iteration), so stopped members take
    # a few extra steps that are discarded. The problems are independent: the same iterates
    # as solving each alone.
    work, pos, live = problem, None, torch.isfinite(cost)
    state = (w.clone(), g, H, cost.clone(), mu, nu, scale, floor)
    del H
    bufs = None
    bar = _Bar(progress, max_iter)
    for _ in range(max_iter):
        n_live = int(live.sum())
        if n_live == 0:
            break
        bar.update(n_live)
        if n_live <= 0.8 * live.numel():
            keep = live.nonzero().squeeze(1)
            work, pos, live = work.subset(keep), keep if pos is None else pos[keep], live[keep]
            state = tuple(t[keep] for t in state)
        wa, ga, Ha, ca, mua, nua, sca, fla = state
        mu_d = mua[:, None] * sca  # the damping mu D (diagonal)
        if bufs is None or bufs.shape[0] != Ha.shape[0]:
            bufs = _LMBuffers(Ha)
        damped = bufs.damped  # H + mu D, adding to the diagonal only (no dense diag_embed)
        damped.copy_(Ha)
        damped.diagonal(dim1=-2, dim2=-1).add_(mu_d)
        Lc, info = torch.linalg.cholesky_ex(damped, out=(bufs.factor, bufs.info))
        ok = info == 0
        step = torch.cholesky_solve(-ga[..., None], Lc).squeeze(-1)
        step = torch.nan_to_num(torch.where(ok[:, None], step, torch.zeros_like(step)), 0.0, 0.0, 0.0)
        w_new = wa + step
        c_new, g_new, H_new = work.linearize(w_new.view(-1, M, K), bufs.take_spare())
        pred = 0.5 * (step * (mu_d * step - ga)).sum(-1)
        actual = ca - c_new
        rho = actual / pred.clamp_min(tiny)
        acc = ok & torch.isfinite(c_new) & (actual > 0) & (pred > 0)
        a1 = acc[:, None]
        # 1 - (2 rho - 1)^3, by torch functions (the operators' Python wrappers cost more)
        shrink = torch.clamp(torch.rsub(torch.pow(2 * rho - 1, 3), 1), min=1.0 / 3.0)
        sc_new = torch.where(a1, torch.maximum(sca, H_new.diagonal(dim1=-2, dim2=-1)), sca)
        wn, gn = torch.where(a1, w_new, wa), torch.where(a1, g_new, ga)
        cn, mun = torch.where(acc, c_new, ca), torch.where(acc, mua * shrink, mua * nua)
        nun = torch.where(acc, torch.full_like(nua, 2.0), nua * 2)
        state = (wn, gn, _keep_rejected(H_new, Ha, acc), cn, mun, nun, sc_new, fla)
        bufs.spare = Ha if Ha.shape == H_new.shape and Ha.is_contiguous() else None
        del Ha
        small_red = acc & (actual <= ftol * ca) & (pred <= ftol * ca)
        small_step = _norm(step) <= xtol * (_norm(wn) + xtol)
        small_grad = gn.abs().amax(-1) <= gtol * (1 + cn)
        exact = cn <= fla
        stuck = mun > 1e30
        done = small_red | small_step | small_grad | exact | stuck
        if pos is None and n_live == B:  # all iterating: whole-tensor updates (fewer ops)
            iters += 1
            cost = cn.clone()
            converged = done & ~stuck
            if bool(done.any()):
                w[done] = wn[done]
            live = ~done
        else:
            ids = torch.arange(B, device=w.device) if pos is None else pos
            at = ids[live]
            iters[at] += 1
            cost[at] = cn[live]
            converged[at] = (done & ~stuck)[live]
            fin = live & done
            w[ids[fin]] = wn[fin]
            live = live & ~done
        history.append(cost.clone())
    ids = torch.arange(B, device=w.device) if pos is None else pos
    w[ids[live]] = state[0][live]  # those stopped by max_iter
    bar.close()
    return w.view(B, M, K), SolveInfo(cost, iters, converged, history)


class _LMBuffers:
    """Work arrays of one LM working set, reused across iterations: fresh ``(B, D, D)``
    arrays each iteration are fresh pages for the kernel to fault in and zero (Table I's step
    1: 2 400 problems, 20 MB per array, about 14 000 page faults per iteration before)."""

    def __init__(self, H: Tensor):
        self.shape = H.shape
        self.damped = torch.empty_like(H, memory_format=torch.contiguous_format)
        self.factor = torch.empty_like(self.damped).mT  # LAPACK's column-major layout
        self.info = torch.empty(H.shape[0], dtype=torch.int32, device=H.device)
        self.spare: Tensor | None = None  # a free Gauss-Newton array (the previous iterate's)

    def take_spare(self) -> Tensor | None:
        spare, self.spare = self.spare, None
        return spare


def _norm(x: Tensor) -> Tensor:
    """``x.norm(dim=-1)`` without its Python dispatch (the same kernel)."""
    return torch.linalg.vector_norm(x, dim=-1)


def _keep_rejected(H_new: Tensor, H: Tensor, acc: Tensor) -> Tensor:
    """``torch.where(acc, H_new, H)`` written into ``H_new`` (rejected steps are few; this
    saves a fresh ``(B, D, D)`` array per iteration)."""
    rej = (~acc).nonzero().squeeze(1)
    if rej.numel():
        H_new[rej] = H[rej]
    return H_new


class _Bar:
    """A tqdm bar over solver iterations, or nothing when ``desc`` is ``None``; it closes itself
    when garbage-collected too (an exception inside the loop leaves no dangling bar)."""

    def __init__(self, desc: str | None, total: int):
        self.bar = None
        if desc:
            from tqdm.auto import tqdm

            self.bar = tqdm(total=total, desc=desc, leave=False)

    def update(self, n_active: int) -> None:
        if self.bar is not None:
            self.bar.update(1)
            self.bar.set_postfix(active=n_active, refresh=False)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None

    __del__ = close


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
        W = W0[b : b + 1].detach().clone(memory_format=torch.contiguous_format).requires_grad_(True)
        n_it = 0
        hist = []
        with torch.no_grad():
            c_prev = float(sub.cost(W))
        hist.append(c_prev)
        best = W.detach().clone()  # returned: the iterate of the lowest finite cost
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

            def closure(sub=sub, W=W, scale=scale, opt=opt):
                opt.zero_grad()
                loss = sub.cost(W).sum() * scale
                loss.backward()
                return loss

            opt.step(closure)
            n_it += opt.state[W].get("n_iter", 0)
            with torch.no_grad():
                c = float(sub.cost(W))
            hist.append(c)
            if not math.isfinite(c):  # e.g. a float32 line search that overflowed
                break
            rel = (c_prev - c) / max(c_prev, 1e-300)
            if c <= c_prev:
                best.copy_(W.detach())
            c_prev = min(c, c_prev)
            if rel <= ftol:
                break
        out[b] = best[0]
        costs.append(c_prev)
        iters.append(n_it)
        history.append(hist)
    cost = torch.tensor(costs, dtype=W0.dtype, device=W0.device)
    conv = torch.isfinite(cost)
    # cost after each round (padded with the last one), like LM's per-iteration history
    T = max((len(h) for h in history), default=1)
    hist = [
        torch.tensor([h[min(i, len(h) - 1)] for h in history], dtype=W0.dtype, device=W0.device)
        for i in range(T)
    ]
    return out, SolveInfo(cost, torch.tensor(iters), conv, hist or [cost])


def solve(problem: BasisLeastSquares, W0: Tensor, solver: str = "lm", **kw) -> tuple[Tensor, SolveInfo]:
    """Dispatch to :func:`levenberg_marquardt` (``"lm"``) or :func:`lbfgs` (``"lbfgs"``)."""
    if solver == "lm":
        return levenberg_marquardt(problem, W0, **kw)
    if solver == "lbfgs":
        return lbfgs(problem, W0, **kw)
    raise ValueError(f"solver must be one of {SOLVERS}, got {solver!r}")
