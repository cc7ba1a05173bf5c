"""``torch.optim.LBFGS`` on the library's least-squares problems, one problem at a time."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from .._cancel import checkpoint
from .problem import BasisLeastSquares, SolveInfo

__all__ = ["LBFGS", "lbfgs"]


@dataclass(frozen=True)
class LBFGS:
    """The :class:`~torch_constraints.solvers.Solver` ``"lbfgs"`` (the design card's
    ``torch.optim.LBFGS``): :func:`lbfgs` with these settings. It shows no progress bar."""

    rounds: int = 4
    ftol: float = 1e-12

    def __call__(
        self, problem: BasisLeastSquares, W0: Tensor, max_iter: int = 100, progress: str | None = None
    ) -> tuple[Tensor, SolveInfo]:
        return lbfgs(problem, W0, max_iter, self.rounds, self.ftol)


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
    if W0[0].numel() == 0:  # no unknowns (K = 0): nothing to optimise, the cost is what it is
        with torch.no_grad():
            cost = problem.cost(W0)
        done = torch.ones(B, dtype=torch.bool, device=W0.device)
        return W0.clone(), SolveInfo(cost, torch.zeros(B, dtype=torch.long), done, [cost])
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
                checkpoint()  # a split batch's worker stops here when interrupted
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
