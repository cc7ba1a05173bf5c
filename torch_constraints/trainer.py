"""The learning pipeline: step 1 (eq. 6), the greedy rank loop of Alg. 1/2 ranked by eq. (10).

:class:`Trainer` fits ``B`` independent problems at once; every optimisation (restarts
included) is one batched solve.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import torch
from torch import Tensor

from .basis import RBFBasis
from .models import ConstraintModel, NullSpaceComponent, NullSpaceResidual, RowResidual, append_row
from .solvers import BasisLeastSquares, solve
from .spherical import unit_to_angles

__all__ = ["Trainer", "TrainInfo"]

# Candidate basis sizes for ``"auto"``: grids for P <= 2, k-means sizes otherwise.
AUTO_GRID_SIZES = (16, 25, 36, 49, 64)
AUTO_KMEANS_SIZES = (10, 20, 50, 100)
# Width factors (times the mean distance between centres) tried by ``ns_width="auto"``.
NS_WIDTHS = (0.35, 0.7, 1.4, 2.8)


@dataclass
class TrainInfo:
    """What training did. ``eq10 (B, S_max + 1)``: eq. (10) on the training data after
    ``0..S_max`` rows (normalised units; ``nan`` past the last row tried); ``ns_cost (B,)`` the
    final eq. (6); ``ns_basis`` / ``constraint_basis`` the sizes used; ``row_kind (B, S_max)``
    ``0`` constant, ``1`` state-dependent; ``log`` a list of ``(tag, step, values)``."""

    eq10: Tensor
    ns_cost: Tensor
    ns_basis: int
    constraint_basis: int
    row_kind: Tensor
    log: list = field(default_factory=list)


def _split_masks(B: int, N: int, frac: float, seed: int, like: Tensor) -> tuple[Tensor, Tensor]:
    """Deterministic train/validation 0-1 weights ``(B, N)`` (same split for every problem)."""
    g = torch.Generator().manual_seed(seed + 7919)
    perm = torch.randperm(N, generator=g)
    n_val = max(1, int(round(frac * N)))
    val = torch.zeros(N, dtype=like.dtype)
    val[perm[:n_val]] = 1
    val = val.to(like.device).expand(B, N)
    return 1 - val, val


def _folds(B: int, N: int, folds: int, frac: float, seed: int, like: Tensor):
    """Train/validation weights ``(B, N)``: one split with a ``frac`` validation share, or
    ``folds``-fold cross-validation (the same partition for every problem)."""
    if folds <= 1:
        return [_split_masks(B, N, frac, seed, like)]
    g = torch.Generator().manual_seed(seed + 7919)
    perm = torch.randperm(N, generator=g)
    out = []
    for f in range(folds):
        val = torch.zeros(N, dtype=like.dtype)
        val[perm[f::folds]] = 1
        val = val.to(like.device).expand(B, N)
        out.append((1 - val, val))
    return out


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


class Trainer:
    """Learns ``u_ns`` by eq. (6), then constraint rows one at a time (Alg. 2, or Alg. 1 when
    candidate rows ``features`` are given) while eq. (10) falls (§III-C).

    Args:
        ns_basis: RBFs of ``u_ns`` (int or ``"auto"``: chosen by held-out eq. (6)).
        ns_width: RBF width of ``u_ns`` as a factor of the mean distance between centres, or
            ``"auto"`` (per problem, by held-out eq. (6) among :data:`NS_WIDTHS`).
        constraint_basis: RBFs of each row's angles (int, ``1`` = state-independent rows, or
            ``"auto"``).
        centres: ``"auto"``, ``"grid"`` or ``"kmeans"``.
        max_rank: most rows to try (default: ``Q``, or ``min(R, Q)`` with features).
        objective: ``"eq8"`` (default; eq. 12 with features) or ``"eq10"`` to fit rows; the
            rank is always chosen by eq. (10). Eq. (8) is Algorithm 2's: with eq. (10) the best
            *single* row of a rank-2 constraint follows the data's task motion, which is not a
            smooth function of the state (planar arm, true u_ns: NPPE 2.2 against 2e-5).
        row_model: ``"auto"`` picks, per row and problem, a constant or a state-dependent row by
            held-out eq. (10); ``"constant"`` or ``"rbf"`` force one.
        row_ridge: weight of the penalty pulling state-dependent angles towards a constant.
        row_select_ratio: with ``row_model="auto"`` a state-dependent row is taken only if its
            held-out eq. (10) is below this fraction of the constant row's, unless the constant
            row's held-out eq. (10) exceeds ``row_floor_factor`` times the error floor of
            ``u_ns`` (then the better of the two is taken).
        solver: ``"lm"`` (batched Levenberg–Marquardt, default) or ``"lbfgs"``.
        ns_restarts, row_restarts: starts per optimisation (the best is kept).
        rank_rel_tol, rank_abs_tol: a row is kept only if it lowers eq. (10) by more than
            ``rank_rel_tol`` of its current value *and* ``rank_abs_tol`` of ``sum ||u||^2``.
        max_iter: iteration bound of every solve.
        select_iter: iteration bound of the step-1 fits that only rank candidates.
        ns_folds: ``1`` (one split with ``val_frac`` held out) or the number of folds of the
            cross-validation that ranks step-1 candidates.
        seed: seeds k-means, restarts and the validation split.
        progress: show a tqdm bar over the rank steps.
    """

    def __init__(
        self,
        ns_basis: int | str = 16,
        ns_width: float | str = "auto",
        constraint_basis: int | str = 16,
        centres: str = "auto",
        max_rank: int | None = None,
        objective: str = "eq8",
        row_model: str = "auto",
        row_ridge: float = 0.0,
        row_select_ratio: float = 1e-3,
        row_floor_factor: float = 1e3,
        solver: str = "lm",
        ns_restarts: int = 2,
        row_restarts: int = 4,
        rank_rel_tol: float = 1e-2,
        rank_abs_tol: float = 1e-7,
        val_frac: float = 0.2,
        max_iter: int = 100,
        select_iter: int = 30,
        ns_folds: int = 1,
        seed: int = 0,
        progress: bool = False,
        writer=None,
    ):
        self.ns_basis = ns_basis
        self.ns_width = ns_width
        self.constraint_basis = constraint_basis
        self.centres = centres
        self.max_rank = max_rank
        self.objective = objective
        self.row_model = row_model
        self.row_ridge = row_ridge
        self.row_select_ratio = row_select_ratio
        self.row_floor_factor = row_floor_factor
        self.solver = solver
        self.ns_restarts = ns_restarts
        self.row_restarts = row_restarts
        self.rank_rel_tol = rank_rel_tol
        self.rank_abs_tol = rank_abs_tol
        self.val_frac = val_frac
        self.max_iter = max_iter
        self.select_iter = select_iter
        self.ns_folds = ns_folds
        self.seed = seed
        self.progress = progress
        self.writer = writer

    # ------------------------------------------------------------------ step 1
    def _ns_starts(self, beta: Tensor, Un: Tensor, w: Tensor, R: int) -> tuple[Tensor, Tensor]:
        """Starts for eq. (6): the least-squares regression ``W_ls`` of ``U`` on ``beta``
        (weights ``w``), ``R - 1`` perturbations of it, and regressions of ``U`` projected on
        ``Q`` directions (``Q = 2``: evenly spaced angles; else seeded random subspaces of
        dimension ``1..Q-1``). A projection start is exact for a constant constraint whose null
        space it hits, and it reaches basins that perturbing ``W_ls`` does not (linear toy:
        every trial right, against about 1 in 10 wrong without them).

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
        reg = 1e-10 * G.diagonal(dim1=-2, dim2=-1).sum(-1).clamp_min(1e-300)
        G = G + reg[:, None, None] * torch.eye(M, dtype=G.dtype, device=G.device)
        Wt = torch.linalg.solve(G[:, None], bw.transpose(1, 2)[:, None] @ Tg)  # (B, 1+Q', M, Q)
        W_ls = Wt[:, 0]
        # One perturbation pattern for all problems: results do not depend on the batch.
        noise = torch.randn(R, M, Q, generator=gen, dtype=Un.dtype).to(Un.device).expand(B, R, M, Q).clone()
        noise[:, 0] = 0
        spread = W_ls.std(dim=(1, 2), keepdim=True).clamp_min(1e-3)[:, None]
        perturbed = W_ls[:, None] + 0.5 * spread * noise
        return W_ls, torch.cat([perturbed, Wt[:, 1:]], dim=1)

    def _ns_solve(self, beta: Tensor, Un: Tensor, W0: Tensor, weight: Tensor | None, max_iter=None):
        """Eq. (6) by the chosen solver for ``B`` problems from ``W0 (B, M, Q)``.

        The solve runs in whitened features ``beta T`` (``T = V S^-1`` from the SVD of the
        weighted ``beta``): wide normalised RBFs are nearly collinear (condition numbers up to
        1e8 on the toy), and whitening cut the LM iterations 3-5x and found better minima.
        """
        T, Tinv = _whitening(beta, weight)
        prob = BasisLeastSquares(beta @ T, NullSpaceResidual(Un), Un.shape[-1], weight)
        W, info = solve(prob, Tinv @ W0, self.solver, max_iter=max_iter or self.max_iter)
        return T @ W, info

    def _step1(self, X: Tensor, Un: Tensor, M: int):
        """Step 1, eq. (6), with model selection on held-out points.

        Every start (the least-squares regression of ``U`` on ``beta`` and perturbations of it)
        at every RBF width (``ns_width``, or each factor of :data:`NS_WIDTHS` times the mean
        distance between centres) is fitted on a training split; per problem, the fit with the
        lowest held-out eq. (6) residual wins and is polished on all points. Held-out, not
        training, residuals decide because eq. (6) has spurious minima that fit the training
        points *better* than the right solution (measured on the toy: choosing the lowest
        training cost among restarts picked NNCE 0.36 over 2e-8). Fits that collapse towards
        the trivial minimiser ``u_ns -> 0`` (under a quarter of the energy of the problem's most
        energetic candidate) lose to any that do not.

        Returns the basis (widths chosen per problem), weights ``(B, M, Q)``, the final
        eq. (6) cost ``(B,)``, the solver info of the polish and the held-out score ``(B,)``.
        """
        B, N, Q = Un.shape
        base = RBFBasis.fit(X, M, self.centres, seed=self.seed)
        factors_list = NS_WIDTHS if self.ns_width == "auto" else (float(self.ns_width),)
        C, R = len(factors_list), max(1, self.ns_restarts)
        factors = torch.tensor(factors_list, dtype=X.dtype, device=X.device)
        rep = lambda t, k: t.repeat_interleave(k, dim=0)  # noqa: E731
        cand = RBFBasis(rep(base.centres, C), rep(base.width, C) * factors.repeat(B))
        Xc, Uc = rep(X, C), rep(Un, C)
        beta = cand(Xc)  # (B*C, N, M)
        Ws, scores, energies = [], [], []
        for tr, va in _folds(B, N, self.ns_folds, self.val_frac, self.seed, Un):
            trc = rep(tr, C)
            _, W0 = self._ns_starts(beta, Uc, trc, R)
            Rs = W0.shape[1]
            # Ranking the candidates needs no tight convergence: the winner is polished below.
            W, _ = self._ns_solve(
                rep(beta, Rs), rep(Uc, Rs), W0.reshape(B * C * Rs, M, Q), rep(trc, Rs), self.select_iter
            )
            r = NullSpaceResidual(rep(Uc, Rs))(rep(beta, Rs) @ W, slice(None))[..., 0]
            vr = rep(rep(va, C), Rs)
            sc = torch.nan_to_num((r.square() * vr).sum(-1) / vr.sum(-1).clamp_min(1), nan=math.inf)
            Ws.append(W.view(B, C * Rs, M, Q))
            scores.append(sc.view(B, C * Rs))
            energies.append(((rep(beta, Rs) @ W).square().sum(-1) * rep(trc, Rs)).sum(-1).view(B, C * Rs))
        R = Rs
        fold_scores = torch.stack(scores)  # (F, B, C*R)
        score, energy = fold_scores.mean(0), torch.stack(energies).mean(0)
        collapsed = energy < 0.25 * energy.median(1, keepdim=True).values
        score = torch.where(collapsed & ~collapsed.all(1, keepdim=True), math.inf, score)
        # Near-ties (e.g. u = pi, where every projection start fits eq. (6) exactly) go to the
        # fit that explains most of u: no task structure is invented that the data do not need.
        near = score <= score.amin(1, keepdim=True) * 1.001 + 1e-12
        best = torch.where(near, energy, -math.inf).argmax(1)
        ar = torch.arange(B, device=X.device)
        # Polish the winner's best fold fit on all points.
        fold = fold_scores[:, ar, best].argmin(0)
        W_best = torch.stack(Ws)[fold, ar, best]
        basis = RBFBasis(base.centres, base.width * factors[best // R])
        W_fin, info = self._ns_solve(basis(X), Un, W_best, None)
        return basis, W_fin, info.cost, info, score[ar, best]

    def _ns_auto_size(self, X: Tensor, Un: Tensor) -> int:
        """``ns_basis="auto"``: the smallest size within 5 % of the best held-out eq. (6)."""
        P = X.shape[-1]
        sizes = AUTO_GRID_SIZES if P <= 2 else AUTO_KMEANS_SIZES
        N = X.shape[1]
        sizes = [m for m in sizes if m <= max(1, N // 4)] or [min(sizes[0], N)]
        scores = torch.stack([self._step1(X, Un, m)[-1].mean() for m in sizes])
        ok = scores <= scores.min() * 1.05
        return sizes[int(ok.nonzero()[0])]

    # ------------------------------------------------------------------ step 2
    def _const_inits(self, Uns, Uts, prev, Phi, R, n_random):
        """Candidate constant directions ``(B, C, R)`` for the next row."""
        B, N, Q = Uns.shape
        eye = torch.eye(R, dtype=Uns.dtype, device=Uns.device)
        cands = []
        if Phi is None:
            # Closed form of eq. (10) (or (8)) for a constant row in the complement: top
            # eigenvector of sum_n Pp (u_ts u_ts^T - u_ns u_ns^T) Pp, earlier rows penalised.
            Pp = eye - prev.transpose(-1, -2) @ prev  # (B, N, R, R)
            Dm = -Uns[..., :, None] * Uns[..., None, :]
            if self.objective == "eq10":
                Dm = Dm + Uts[..., :, None] * Uts[..., None, :]
            S = (Pp @ Dm @ Pp).sum(1)
            kappa = Dm.abs().sum((1, 2, 3)).clamp_min(1.0) * 10
            S = S - kappa[:, None, None] * (eye - Pp).mean(1)
            _, vecs = torch.linalg.eigh(S)
            cands.append(vecs[..., -1])
        else:
            cands.extend(eye[r].expand(B, R) for r in range(R))
        gen = torch.Generator().manual_seed(self.seed + 2 + prev.shape[-2])
        for _ in range(n_random):
            v = torch.randn(R, generator=gen, dtype=Uns.dtype).to(Uns.device).expand(B, R)
            cands.append(v / v.norm(dim=-1, keepdim=True))
        return torch.stack(cands, dim=1)

    def _row_solve(self, beta, Uns, Uts, prev, Phi, W0, weight, ridge):
        """One batched solve of a row; ``W0 (B*C, M, R-1)`` for ``C`` starts per problem."""
        B = Uns.shape[0]
        C = W0.shape[0] // B
        rep = lambda t: None if t is None else t.repeat_interleave(C, dim=0)  # noqa: E731
        res = RowResidual(rep(prev), rep(Uns), rep(Uts), rep(Phi), self.objective)
        prob = BasisLeastSquares(rep(beta), res, W0.shape[-1], rep(weight), ridge)
        W, info = solve(prob, W0, self.solver, max_iter=self.max_iter)
        cost = torch.nan_to_num(info.cost.view(B, C), nan=math.inf)
        best = cost.argmin(1)
        return W.view(B, C, *W.shape[1:])[torch.arange(B), best], cost[torch.arange(B), best]

    def _row_cost(self, beta, W, Uns, Uts, prev, Phi, weight):
        """Eq. (10) after adding the row ``W`` (per problem, weighted points)."""
        res = RowResidual(prev, Uns, Uts, Phi, "eq10")
        r = res(beta @ W, slice(None))
        return (r.square().sum(-1) * weight).sum(-1)

    def _fit_row(self, X, basis_c, Uns, Uts, prev, Phi, R):
        """Fit row ``s`` for every problem: constant and (optionally) state-dependent
        candidates; returns weights ``(B, M, R-1)`` and the kind chosen ``(B,)``."""
        B, N, _ = Uns.shape
        K = R - 1
        M = basis_c.num_basis
        kind = torch.zeros(B, dtype=torch.long, device=Uns.device)
        if prev.shape[-2] == R - 1:  # the last row is determined: nothing to fit
            return Uns.new_zeros(B, M, K), kind
        ones = Uns.new_ones(B, N, 1)
        dirs = self._const_inits(Uns, Uts, prev, Phi, R, self.row_restarts)  # (B, C, R)
        C = dirs.shape[1]
        # Starts inside the complement of the earlier rows (their mean over points).
        th0 = unit_to_angles(dirs).reshape(B * C, 1, K)
        W_c, _ = self._row_solve(ones, Uns, Uts, prev, Phi, th0, None, 0.0)
        W_const = W_c.expand(B, M, K).clone()
        if M == 1 or self.row_model == "constant" or K == 0:
            return W_const, kind
        beta = basis_c(X)
        ridge = self.row_ridge * N
        if self.row_model == "rbf":
            W_r, _ = self._row_solve(beta, Uns, Uts, prev, Phi, W_const, None, ridge)
            return W_r, torch.ones_like(kind)
        tr, va = _split_masks(B, N, self.val_frac, self.seed + prev.shape[-2], Uns)
        W_ct, _ = self._row_solve(ones, Uns, Uts, prev, Phi, W_c, tr, 0.0)
        W_rt, _ = self._row_solve(beta, Uns, Uts, prev, Phi, W_ct.expand(B, M, K).clone(), tr, ridge)
        e_c = self._row_cost(ones, W_ct, Uns, Uts, prev, Phi, va)
        e_r = self._row_cost(beta, W_rt, Uns, Uts, prev, Phi, va)
        # Prefer the constant row unless the state-dependent one removes nearly all of its
        # held-out eq. (10) residual. Smooth errors of u_ns are followed by an RBF row and
        # generalise to held-out points, so a mild gain is no evidence: measured ratios
        # e_r / e_c were >= 0.012 for constant toy constraints, ~1e-6 for state-dependent ones.
        # ... unless the constant row is far above the error floor of u_ns (its held-out
        # eq. (6) residual): then it is inadequate and the better held-out row wins. Measured
        # (held-out eq. 10 per point / eq. 6): <= 445 for constant toy constraints, >= 2.5e3 on
        # the planar arm, >= 9e4 on the state-dependent toy.
        floor = self._ns_floor(va)
        inadequate = e_c / va.sum(-1) > self.row_floor_factor * floor
        use_rbf = e_r < torch.where(inadequate, 1.0, self.row_select_ratio) * e_c
        if bool(use_rbf.any()):
            W_r, _ = self._row_solve(beta, Uns, Uts, prev, Phi, W_rt, None, ridge)
            W_const = torch.where(use_rbf[:, None, None], W_r, W_const)
        return W_const, use_rbf.long()

    def _refine_last_rows(self, weights, kinds, active_cols, prevs, beta_c, Uns, Uts, Phi, R):
        """Refit each problem's last kept row by eq. (10), given the rows before it.

        Eq. (8) fits the rows (a single row of a rank-2 constraint is ill-posed under eq. 10),
        but once the rank is known the last row is well-posed under eq. (10), which also uses
        ``u_ts`` (state-dependent toy, ns_basis=36: NPPE 6e-4 with eq. 8 rows, 3e-5 refined).
        """
        active = torch.stack(active_cols, 1)
        rank = active.sum(1)
        obj, self.objective = self.objective, "eq10"
        try:
            for s in range(len(weights)):
                idx = (rank == s + 1).nonzero().squeeze(1)
                if idx.numel() == 0 or prevs[s].shape[-2] == R - 1:
                    continue
                sub = lambda t, idx=idx: None if t is None else t[idx]  # noqa: E731
                rbf = kinds[s][idx] == 1
                W0 = weights[s][idx]
                ones = Uns.new_ones(idx.numel(), Uns.shape[1], 1)
                Wc, _ = self._row_solve(
                    ones, sub(Uns), sub(Uts), sub(prevs[s]), sub(Phi), W0[:, :1].clone(), None, 0.0
                )
                W_new = Wc.expand_as(W0).clone()
                if bool(rbf.any()):
                    Wr, _ = self._row_solve(
                        beta_c[idx],
                        sub(Uns),
                        sub(Uts),
                        sub(prevs[s]),
                        sub(Phi),
                        W0,
                        None,
                        self.row_ridge * Uns.shape[1],
                    )
                    W_new = torch.where(rbf[:, None, None], Wr, W_new)
                weights[s] = weights[s].index_copy(0, idx, W_new)
        finally:
            self.objective = obj

    def _ns_floor(self, like: Tensor) -> Tensor:
        """Per-point error floor ``(B,)`` of ``u_ns``: step 1's held-out eq. (6) residual
        (``inf`` when ``u_ns`` was given, so that only the ratio rule applies)."""
        score = getattr(self, "_ns_score", None)
        if score is None:
            return torch.full(like.shape[:1], math.inf, dtype=like.dtype, device=like.device)
        return score + 1e-12  # normalised units: below this, round-off

    # ------------------------------------------------------------------ the pipeline
    def fit(
        self,
        X: Tensor,
        U: Tensor,
        features: Callable[[Tensor], Tensor] | None = None,
        U_ns: Tensor | None = None,
    ) -> tuple[NullSpaceComponent | None, ConstraintModel, Tensor, TrainInfo]:
        """Learn from ``X (B, N, P)``, ``U (B, N, Q)``.

        Returns the null-space model (``None`` when ``U_ns`` was given), the constraint model,
        ``u_ns`` at the training points ``(B, N, Q)`` and a :class:`TrainInfo`.
        """
        B, N, Q = U.shape
        scale = U.square().sum(-1).mean(-1).sqrt()  # (B,), > 0 (checked by the API)
        Un = U / scale[:, None, None]
        log: list = []

        # Step 1: u_ns by eq. (6).
        if U_ns is None:
            M_ns = self._ns_auto_size(X, Un) if self.ns_basis == "auto" else int(self.ns_basis)
            basis, W, ns_cost, info, self._ns_score = self._step1(X, Un, M_ns)
            ns_model = NullSpaceComponent(basis, W, scale)
            Uns = basis(X) @ W
            log.append(("step1/eq6", [h.view(B, -1)[:, 0] for h in info.history]))
        else:
            self._ns_score = None
            M_ns, ns_model, Uns = 0, None, U_ns / scale[:, None, None]
            ns_cost = NullSpaceResidual(Un)(Uns, slice(None)).square().sum((-1, -2))
        Uts = Un - Uns

        # Step 2: rows, greedily, while eq. (10) falls.
        Phi = features(X) if features is not None else None
        R = Phi.shape[-2] if Phi is not None else Q
        S_max = self.max_rank if self.max_rank is not None else min(R, Q)
        S_max = max(0, min(S_max, R))
        if self.constraint_basis == "auto":
            M_c = 16 if X.shape[-1] <= 2 else 20
        else:
            M_c = int(self.constraint_basis)
        basis_c = RBFBasis.fit(X, M_c, self.centres, seed=self.seed)
        beta_c = basis_c(X) if M_c > 1 else Un.new_ones(B, N, 1)
        prev = Un.new_zeros(B, N, 0, R)
        energy = Un.square().sum((-1, -2))
        E = [Uts.square().sum((-1, -2))]
        growing = torch.ones(B, dtype=torch.bool, device=U.device)
        weights, active_cols, kinds, prevs = [], [], [], []
        steps = range(S_max)
        if self.progress:
            from tqdm.auto import tqdm

            steps = tqdm(steps, desc="rank", leave=False)
        for _ in steps:
            if not bool(growing.any()):
                break
            W_s, kind = self._fit_row(X, basis_c, Uns, Uts, prev, Phi, R)
            ones = Un.new_ones(B, N)
            E_s = self._row_cost(beta_c, W_s, Uns, Uts, prev, Phi, ones)
            drop = E[-1] - E_s
            keep = growing & (drop > self.rank_rel_tol * E[-1]) & (drop > self.rank_abs_tol * energy)
            growing = keep
            weights.append(W_s)
            active_cols.append(keep)
            kinds.append(kind)
            E.append(E_s)
            prevs.append(prev)
            prev = append_row(prev, beta_c @ W_s)
        S_fit = len(weights)
        if self.objective in ("eq8", "eq12") and S_fit:
            self._refine_last_rows(weights, kinds, active_cols, prevs, beta_c, Uns, Uts, Phi, R)
        active = (
            torch.stack(active_cols, 1) if S_fit else torch.zeros(B, 0, dtype=torch.bool, device=U.device)
        )
        eq10 = torch.full((B, S_max + 1), math.nan, dtype=U.dtype, device=U.device)
        eq10[:, : S_fit + 1] = torch.stack(E, 1)
        # Drop trailing rows no problem kept.
        n_keep = int(active.sum(1).max()) if S_fit else 0
        cmodel = ConstraintModel(basis_c, weights[:n_keep], active[:, :n_keep].contiguous(), R, features)
        row_kind = torch.stack(kinds, 1) if kinds else torch.zeros(B, 0, dtype=torch.long)
        info = TrainInfo(eq10, ns_cost, M_ns, M_c, row_kind[:, :n_keep], log)
        return ns_model, cmodel, Uns * scale[:, None, None], info
