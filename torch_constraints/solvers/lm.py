"""Batched Levenberg–Marquardt, the paper's optimiser (§III-D, [14])."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from .._cancel import checkpoint
from .._progress import bar
from .problem import BasisLeastSquares, SolveInfo

__all__ = ["LevenbergMarquardt", "levenberg_marquardt"]


@dataclass(frozen=True)
class LevenbergMarquardt:
    """The :class:`~torch_constraints.solvers.Solver` ``"lm"``: :func:`levenberg_marquardt`
    with these tolerances; every problem of a batch damps, accepts and stops on its own."""

    ftol: float = 1e-10
    xtol: float = 1e-10
    gtol: float = 1e-14

    def __call__(
        self, problem: BasisLeastSquares, W0: Tensor, max_iter: int = 100, progress: str | None = None
    ) -> tuple[Tensor, SolveInfo]:
        return levenberg_marquardt(problem, W0, max_iter, self.ftol, self.xtol, self.gtol, progress)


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
    # it has stopped (a gather costs a good part of an iteration; design notes, "LM work arrays
    # and Gauss–Newton assembly"), so stopped members take a few extra steps that are discarded.
    # The problems are independent: the same iterates as solving each alone.
    work, pos, live = problem, None, torch.isfinite(cost)
    state = (w.clone(), g, H, cost.clone(), mu, nu, scale, floor)
    del H
    bufs = None
    bar = _Bar(progress, max_iter)
    for _ in range(max_iter):
        checkpoint()  # a split batch's worker stops here when interrupted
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
    arrays each iteration are fresh pages for the kernel to fault in and zero (design notes,
    "LM work arrays and Gauss–Newton assembly")."""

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
            self.bar = bar(total=total, desc=desc)

    def update(self, n_active: int) -> None:
        if self.bar is not None:
            self.bar.update(1)
            self.bar.set_postfix(active=n_active, refresh=False)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None

    __del__ = close
