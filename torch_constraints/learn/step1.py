"""Step 1 (§III-A): the null-space component ``u_ns = W^T beta(x)`` by eq. (6), with model
selection of the RBF width and the start on held-out points."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from .._ops import linear_solve
from ..basis import RBFBasis, length_unit
from ..solvers import BasisLeastSquares, SolveInfo, Solver
from .record import Recorder
from .residuals import NullSpaceResidual
from .splits import folds

__all__ = ["Step1", "Step1Fit", "normalise", "NS_WIDTHS", "AUTO_GRID_SIZES", "AUTO_KMEANS_SIZES"]

#: width factors (times the mean distance between centres) tried by ``ns_width="auto"``
NS_WIDTHS = (0.35, 0.7, 1.4, 2.8)
#: candidate basis sizes of ``ns_basis="auto"``: grids for ``P <= 2``, k-means sizes otherwise
AUTO_GRID_SIZES = (16, 25, 36, 49, 64)
AUTO_KMEANS_SIZES = (10, 20, 50, 100)


def normalise(U: Tensor) -> tuple[Tensor, Tensor]:
    """``U / scale`` and ``scale (B,)``, the RMS of each problem's ``U`` (> 0, checked by the
    API), taken in a power-of-two unit (exact) where squares of ``U`` would under- or overflow.
    Learning runs in these units so that its tolerances are scale-free (design notes,
    "Normalised units")."""
    unit = length_unit(U.abs().amax((-1, -2)))
    scale = (U / unit[:, None, None]).square().sum(-1).mean(-1).sqrt() * unit
    return U / scale[:, None, None], scale


def _held_out_eq6(beta: Tensor, U: Tensor, W: Tensor, val: Tensor) -> Tensor:
    """Mean eq. (6) residual ``(B,)`` of ``u_ns = beta W`` on the points weighted by ``val``
    (``inf`` where it is not finite)."""
    r = NullSpaceResidual(U)(beta @ W, slice(None))[..., 0]
    return torch.nan_to_num((r.square() * val).sum(-1) / val.sum(-1).clamp_min(1), nan=math.inf)


def _energy(beta: Tensor, W: Tensor, w: Tensor) -> Tensor:
    """``sum_n w_n ||u_ns(x_n)||^2`` ``(B,)`` of ``u_ns = beta W``."""
    return ((beta @ W).square().sum(-1) * w).sum(-1)


def _lose_collapsed(score: Tensor, energy: Tensor) -> Tensor:
    """``score (B, K)`` of candidates with ``inf`` for fits that collapsed towards the trivial
    minimiser ``u_ns -> 0`` (under a quarter of the median candidate's energy), unless every
    candidate of the problem did (design notes, "Collapsed fits lose")."""
    collapsed = energy < 0.25 * energy.median(1, keepdim=True).values
    return torch.where(collapsed & ~collapsed.all(1, keepdim=True), math.inf, score)


def _whitening(beta: Tensor, weight: Tensor | None, rtol: float = 1e-7) -> tuple[Tensor, Tensor]:
    """``T (B, M, M)`` with orthonormal columns of ``sqrt(w) beta T`` and its (pseudo-)inverse;
    directions with singular values below ``rtol`` of the largest are dropped."""
    bw = beta if weight is None else beta * weight[..., None].sqrt()
    _, S, Vh = torch.linalg.svd(bw, full_matrices=False)
    keep = S > rtol * S[:, :1]
    S_safe = torch.where(keep, S, torch.ones_like(S))
    T = Vh.transpose(1, 2) * torch.where(keep, 1 / S_safe, torch.zeros_like(S))[:, None, :]
    Tinv = Vh * torch.where(keep, S, torch.zeros_like(S))[:, :, None]
    return T, Tinv


@dataclass(frozen=True)
class Step1Fit:
    """Step 1's result: the basis (widths chosen per problem), weights ``W (B, M, Q)``, the
    final eq. (6) cost ``(B,)``, the solver info of the final solve (``None`` when not
    polished) and the held-out score ``(B,)`` of the chosen candidate."""

    basis: RBFBasis
    W: Tensor
    cost: Tensor
    info: SolveInfo | None
    score: Tensor


@dataclass(frozen=True)
class Step1:
    """Eq. (6) with model selection on held-out points (options: see
    :class:`~torch_constraints.Trainer`)."""

    solver: Solver
    centres: str = "auto"
    width: float | str = "auto"
    restarts: int = 2
    val_frac: float = 0.2
    folds: int = 1
    select_iter: int = 30
    select_keep: int | None = None
    max_iter: int = 100
    polish_iter: int = 20
    seed: int = 0

    def starts(self, beta: Tensor, Un: Tensor, w: Tensor, R: int) -> tuple[Tensor, Tensor]:
        """Starts for eq. (6): the least-squares regression ``W_ls`` of ``U`` on ``beta``
        (weights ``w``), ``R - 1`` perturbations of it, and regressions of ``U`` projected on
        ``Q`` directions (``Q = 2``: evenly spaced angles; else seeded random subspaces of
        dimension ``1..Q-1``). A projection start is exact for a constant constraint whose null
        space it hits, and it reaches basins that perturbing ``W_ls`` does not (design notes,
        "Projection starts").

        Returns ``W_ls (B, M, Q)`` and all starts ``(B, R + Q, M, Q)``.
        """
        B, N, M = beta.shape
        Q = Un.shape[-1]
        gen = torch.Generator().manual_seed(self.seed + 1)
        targets = [Un]
        if Q > 1:
            for i in range(Q):
                if Q == 2:
                    ang = torch.tensor(math.pi * (i + 0.5) / Q)
                    D = torch.stack([torch.cos(ang), torch.sin(ang)])[:, None]
                else:
                    D = torch.linalg.qr(torch.randn(Q, 1 + i % (Q - 1), generator=gen))[0]
                D = D.to(Un)
                targets.append(Un @ D @ D.T)
        Tg = torch.stack(targets, 1)  # (B, 1 + Q', N, Q)
        bw = beta * w[..., None]
        G = bw.transpose(1, 2) @ beta
        # 1e-10 tr(G), or more where that is below the dtype's resolution (float32)
        rel = max(1e-10, 10 * torch.finfo(G.dtype).eps)
        reg = rel * G.diagonal(dim1=-2, dim2=-1).sum(-1).clamp_min(torch.finfo(G.dtype).tiny)
        G = G + reg[:, None, None] * torch.eye(M, dtype=G.dtype, device=G.device)
        Wt = linear_solve(G[:, None], bw.transpose(1, 2)[:, None] @ Tg)  # (B, 1+Q', M, Q)
        W_ls = Wt[:, 0]
        # One perturbation pattern for all problems: results do not depend on the batch.
        noise = torch.randn(R, M, Q, generator=gen, dtype=Un.dtype).to(Un.device).expand(B, R, M, Q).clone()
        noise[:, 0] = 0
        if W_ls[0].numel() > 1:
            spread = W_ls.std(dim=(1, 2), keepdim=True).clamp_min(1e-3)[:, None]
        else:  # one RBF and Q = 1: no spread to measure (std of one value is NaN)
            spread = W_ls.new_full((W_ls.shape[0], 1, 1, 1), 1e-3)
        perturbed = W_ls[:, None] + 0.5 * spread * noise
        return W_ls, torch.cat([perturbed, Wt[:, 1:]], dim=1)

    def solve(
        self,
        beta: Tensor,
        Un: Tensor,
        W0: Tensor,
        weight: Tensor | None,
        max_iter: int | None = None,
        progress: str | None = None,
    ) -> tuple[Tensor, SolveInfo]:
        """Eq. (6) by the solver for ``B`` problems from ``W0 (B, M, Q)``.

        The solve runs in whitened features ``beta T`` (``T = V S^-1`` from the SVD of the
        weighted ``beta``): wide normalised RBFs are nearly collinear, and whitening cuts the
        iterations and finds better minima (design notes, "Whitened eq. (6) solves").
        """
        T, Tinv = _whitening(beta, weight)
        prob = BasisLeastSquares(beta @ T, NullSpaceResidual(Un), Un.shape[-1], weight)
        W, info = self.solver(prob, Tinv @ W0, max_iter=max_iter or self.max_iter, progress=progress)
        return T @ W, info

    def fit(
        self,
        X: Tensor,
        Un: Tensor,
        M: int,
        sub: Tensor | None,
        groups: Tensor | None,
        recorder: Recorder | None = None,
        polish: bool = True,
    ) -> Step1Fit:
        """Step 1 on ``X (B, N, P)``, normalised ``Un (B, N, Q)`` with ``M`` RBFs.

        Every start (the least-squares regression of ``U`` on ``beta`` and perturbations of it)
        at every RBF width (``width``, or each factor of :data:`NS_WIDTHS` times the mean
        distance between centres) is fitted on a training split; per problem, the fit with the
        lowest held-out eq. (6) residual wins and is polished on all points. Held-out, not
        training, residuals decide because eq. (6) has spurious minima that fit the training
        points *better* than the right solution (design notes, "Step 1: held-out selection of
        width and start"). Fits that collapse towards the trivial minimiser ``u_ns -> 0`` lose
        to any that do not.

        With ``sub`` (point indices, :func:`~torch_constraints.learn.splits.selection_points`)
        the candidates are fitted and ranked on those points only (``groups`` are all points'
        labels); the polish always uses all points. ``polish=False`` returns after ranking
        (the subsample fit, info ``None``).
        """
        # with a subsample, k-means runs on it too (on all of a large N it is slow; design
        # notes, "Subsampled model selection (select_points)")
        base = RBFBasis.fit(X if sub is None else X[:, sub], M, self.centres, seed=self.seed)
        Xa, Ua = X, Un
        if sub is not None:
            X, Un = X[:, sub], Un[:, sub]
            groups = None if groups is None else groups[sub.cpu()]
        B, N, Q = Un.shape
        factors_list = NS_WIDTHS if self.width == "auto" else (float(self.width),)
        C, R = len(factors_list), max(1, self.restarts)
        factors = torch.tensor(factors_list, dtype=X.dtype, device=X.device)
        rep = lambda t, k: t.repeat_interleave(k, dim=0)  # noqa: E731
        cand = RBFBasis(rep(base.centres, C), rep(base.width, C) * factors.repeat(B), rep(base.scale, C))
        Xc, Uc = rep(X, C), rep(Un, C)
        beta = cand(Xc)  # (B*C, N, M)
        Ws, scores, energies = [], [], []
        for tr, va in folds(B, N, self.folds, self.val_frac, self.seed, Un, groups):
            trc = rep(tr, C)
            _, W0 = self.starts(beta, Uc, trc, R)
            Rs = W0.shape[1]
            bR, UR, tR, vr = rep(beta, Rs), rep(Uc, Rs), rep(trc, Rs), rep(rep(va, C), Rs)

            # Ranking the candidates needs no tight convergence: the winner is polished below.
            keep = self.select_keep
            halving = keep is not None and keep < C * Rs and self.select_iter >= 3
            it1 = self.select_iter // 3 if halving else self.select_iter
            W, _ = self.solve(bR, UR, W0.reshape(B * C * Rs, M, Q), tR, it1)
            sc = _held_out_eq6(bR, UR, W, vr)
            if halving:  # successive halving: only each problem's `keep` best go on
                rank_sc = _lose_collapsed(sc.view(B, C * Rs), _energy(bR, W, tR).view(B, C * Rs))
                top = rank_sc.topk(keep, dim=1, largest=False).indices
                idx = (torch.arange(B, device=top.device)[:, None] * (C * Rs) + top).flatten()
                W_top, _ = self.solve(bR[idx], UR[idx], W[idx], tR[idx], self.select_iter - it1)
                W = W.index_copy(0, idx, W_top)
                sc_top = _held_out_eq6(bR[idx], UR[idx], W_top, vr[idx])
                sc = torch.full_like(sc, math.inf).index_copy(0, idx, sc_top)
            Ws.append(W.view(B, C * Rs, M, Q))
            scores.append(sc.view(B, C * Rs))
            energies.append(_energy(bR, W, tR).view(B, C * Rs))
        R = Rs
        fold_scores = torch.stack(scores)  # (F, B, C*R)
        score, energy = fold_scores.mean(0), torch.stack(energies).mean(0)
        score = _lose_collapsed(score, energy)
        # Near-ties (e.g. u = pi, where every projection start fits eq. (6) exactly) go to the
        # fit that explains most of u: no task structure is invented that the data do not need.
        near = score <= score.amin(1, keepdim=True) * 1.001 + 1e-12
        best = torch.where(near, energy, -math.inf).argmax(1)
        ar = torch.arange(B, device=X.device)
        # Polish the winner's best fold fit on all points.
        fold = fold_scores[:, ar, best].argmin(0)
        W_best = torch.stack(Ws)[fold, ar, best]
        basis = base.with_width(base.width * factors[best // R])
        if not polish:
            return Step1Fit(basis, W_best, score[ar, best], None, score[ar, best])
        # from a subsample fit, the polish starts close: polish_iter bounds it
        bar = "step 1 (eq. 6)" if recorder is not None and recorder.progress else None
        W_fin, info = self.solve(basis(Xa), Ua, W_best, None, None if sub is None else self.polish_iter, bar)
        return Step1Fit(basis, W_fin, info.cost, info, score[ar, best])

    def auto_size(self, X: Tensor, Un: Tensor, sub: Tensor | None, groups: Tensor | None) -> int:
        """``ns_basis="auto"``: the smallest size within 5 % of the best held-out eq. (6)."""
        P = X.shape[-1]
        sizes = AUTO_GRID_SIZES if P <= 2 else AUTO_KMEANS_SIZES
        N = X.shape[1]
        sizes = [m for m in sizes if m <= max(1, N // 4)] or [min(sizes[0], N)]
        scores = torch.stack([self.fit(X, Un, m, sub, groups, polish=False).score.mean() for m in sizes])
        ok = scores <= scores.min() * 1.05
        return sizes[int(ok.nonzero()[0])]
