"""The learning pipeline: step 1 (eq. 6), the greedy rank loop of Alg. 1/2 ranked by eq. (10).

:class:`Trainer` fits ``B`` independent problems at once; every optimisation (restarts
included) is one batched solve.
"""

from __future__ import annotations

import contextlib
import copy
import itertools
import math
import numbers
import threading
from collections.abc import Callable
from dataclasses import dataclass, field

import torch
from torch import Tensor

from ._ops import linear_solve
from .basis import RBFBasis, length_unit, normalised_gaussians
from .models import ConstraintModel, NullSpaceComponent, NullSpaceResidual, RowResidual, append_row
from .solvers import BasisLeastSquares, one_chunk, solve
from .spherical import angles_to_unit, unit_to_angles

__all__ = ["Trainer", "TrainInfo"]

# Candidate basis sizes for ``"auto"``: grids for P <= 2, k-means sizes otherwise.
AUTO_GRID_SIZES = (16, 25, 36, 49, 64)
AUTO_KMEANS_SIZES = (10, 20, 50, 100)
# Width factors (times the mean distance between centres) tried by ``ns_width="auto"``.
NS_WIDTHS = (0.35, 0.7, 1.4, 2.8)
# ``workers="auto"`` splits a batch over threads from this many problems per thread: Table I's
# 150-point toy on two cores, one call (seconds, one thread-batch against two halves): B = 2:
# 0.16 / 0.37, 10: 0.40 / 0.51, 30: 0.88 / 0.88, 50: 1.54 / 1.34, 150: 4.6 / 4.1. Small batches
# are many tiny ops, and two Python threads then wait on each other for the interpreter.
SPLIT_MIN_PROBLEMS = 16
# Ridges ``row_ridge="auto"`` chooses between per problem by held-out eq. (10): none, and the one
# that helped Algorithm 2 on the arm (results/row_ridge.md) but stops fast-turning toy rows.
AUTO_ROW_RIDGES = (0.0, 1e-4)
# RBF width factors (and, for grids, both placements) that ``refine="eq10"`` chooses among by
# leave-one-out eq. (10). Wide widths make the normalised basis near-polynomial, which the
# smooth toy policies want (linear, limit cycle: 8.0); the sinusoid wants ~0.4 (cells).
REFINE_WIDTHS = (0.3, 0.35, 0.4, 0.45, 0.5, 0.6, 0.7, 1.0, 1.4, 2.0, 2.8, 4.0, 5.6, 8.0)
REFINES = ("none", "eq10")


@dataclass
class TrainInfo:
    """What training did. ``eq10 (B, S_max + 1)``: eq. (10) on the training data after
    ``0..S_max`` rows (normalised units; ``nan`` past the last row tried); ``ns_cost (B,)`` the
    final eq. (6); ``ns_basis`` / ``constraint_basis`` the sizes used; ``row_kind (B, S_max)``
    ``0`` constant, ``1`` state-dependent; ``log`` a list of ``(tag, history)`` with ``history``
    ``(iterations + 1, B, restarts)`` costs of one solve (recorded when the trainer has a
    ``writer``); ``choice (B,)`` the row model (``0`` constant, ``1`` mixed, ``2`` RBF);
    ``row_ridge (B,)`` the ridge of each problem's state-dependent rows; ``refined (B,)``
    whether ``refine="eq10"`` refitted the problem (``None``: not asked for)."""

    eq10: Tensor
    ns_cost: Tensor
    ns_basis: int
    constraint_basis: int
    row_kind: Tensor
    log: list = field(default_factory=list)
    choice: Tensor | None = None
    row_ridge: Tensor | None = None
    refined: Tensor | None = None


def _val_orders(N: int, seed: int, groups: Tensor | None) -> Tensor:
    """A seeded random order of the points ``(N,)``; with ``groups`` whole groups (e.g.
    trajectories) stay together, so that held-out points are never neighbours in time of
    training points (which would let a fit of ``u`` itself pass as ``u_ns``)."""
    g = torch.Generator().manual_seed(seed + 7919)
    if groups is None:
        return torch.randperm(N, generator=g)
    ids, inv = torch.unique(groups.cpu(), return_inverse=True)
    rank = torch.randperm(len(ids), generator=g)[inv]  # a random rank per group
    return torch.argsort(rank * N + torch.arange(N), stable=True)


def _val_mask(N: int, idx: Tensor, like: Tensor) -> Tensor:
    val = torch.zeros(N, dtype=like.dtype)
    val[idx] = 1
    return val


def _split_masks(
    B: int, N: int, frac: float, seed: int, like: Tensor, groups: Tensor | None = None
) -> tuple[Tensor, Tensor]:
    """Deterministic train/validation 0-1 weights ``(B, N)`` (same split for every problem)."""
    perm = _val_orders(N, seed, groups)
    if groups is None:
        idx = perm[: max(1, int(round(frac * N)))]
    else:  # a ``frac`` share of the groups, at least one
        gid = torch.unique_consecutive(groups.cpu()[perm], return_inverse=True)[1]
        idx = perm[gid < max(1, int(round(frac * (int(gid.max()) + 1))))]
    val = _val_mask(N, idx, like).to(like.device).expand(B, N)
    return 1 - val, val


def _folds(B: int, N: int, folds: int, frac: float, seed: int, like: Tensor, groups: Tensor | None = None):
    """Train/validation weights ``(B, N)``: one split with a ``frac`` validation share, or
    ``folds``-fold cross-validation (the same partition for every problem); with ``groups``
    whole groups are held out together."""
    if folds <= 1:
        return [_split_masks(B, N, frac, seed, like, groups)]
    perm = _val_orders(N, seed, groups)
    if groups is None:
        parts = [perm[f::folds] for f in range(folds)]
    else:
        gid = torch.unique_consecutive(groups.cpu()[perm], return_inverse=True)[1]
        parts = [perm[gid % folds == f] for f in range(folds)]
    out = []
    for idx in parts:
        val = _val_mask(N, idx, like).to(like.device).expand(B, N)
        out.append((1 - val, val))
    return out


def _subset(idx: Tensor) -> Callable[[Tensor | None], Tensor | None]:
    """Picks the problems ``idx`` of per-problem tensors (``None`` stays ``None``)."""
    return lambda t: None if t is None else t[idx]


def _merge(seqs: dict, choice: Tensor) -> dict:
    """Per problem ``b``, the sequence ``seqs[choice[b]]`` of :meth:`Trainer._grow`; shorter
    sequences are padded with inactive rows (eq. 10 ``nan``: not tried)."""
    if len(seqs) == 1:
        return next(iter(seqs.values()))
    S = max(len(q["weights"]) for q in seqs.values())
    like = next(q["weights"][0] for q in seqs.values() if q["weights"])
    out = None
    for k, q in seqs.items():
        n = S - len(q["weights"])
        B = q["active"].shape[0]
        W = q["weights"] + [torch.zeros_like(like)] * n
        act = torch.cat([q["active"], q["active"].new_zeros(B, n)], 1)
        E = torch.cat([q["E"], torch.full_like(q["E"][:, :1], math.nan).expand(B, n)], 1)
        if out is None:
            out = {"weights": W, "active": act, "E": E}
            continue
        m = choice == k
        out = {
            "weights": [torch.where(m[:, None, None], b, a) for a, b in zip(out["weights"], W, strict=True)],
            "active": torch.where(m[:, None], act, out["active"]),
            "E": torch.where(m[:, None], E, out["E"]),
        }
    return out


def _normalise(U: Tensor) -> tuple[Tensor, Tensor]:
    """``U / scale`` and ``scale (B,)``, the RMS of each problem's ``U`` (> 0, checked by the
    API), taken in a power-of-two unit (exact) where squares of ``U`` would under- or overflow."""
    unit = length_unit(U.abs().amax((-1, -2)))
    scale = (U / unit[:, None, None]).square().sum(-1).mean(-1).sqrt() * unit
    return U / scale[:, None, None], scale


def _pad_rows(t: Tensor, S: int, value=0) -> Tensor:
    """``t (B, s, ...)`` padded along dim 1 to ``S`` with ``value``."""
    pad = t.new_full((t.shape[0], S - t.shape[1], *t.shape[2:]), value)
    return torch.cat([t, pad], 1)


def _merge_logs(logs: list[list], sizes: list[int]) -> list:
    """The ``(tag, history (T, B_i, C))`` logs of the parts of a batch as one log over all
    problems: the k-th entry of a tag in each part is joined (``nan`` where a part has none,
    or past its iterations and restarts)."""
    keys: list = []
    tables = []
    for log in logs:
        seen: dict = {}
        table = {}
        for tag, hist in log:
            key = (tag, seen.get(tag, 0))
            seen[tag] = key[1] + 1
            table[key] = hist
            if key not in keys:
                keys.append(key)
        tables.append(table)
    out = []
    for key in keys:
        hs = [t.get(key) for t in tables]
        like = next(h for h in hs if h is not None)
        T, C = max(h.shape[0] for h in hs if h is not None), max(h.shape[2] for h in hs if h is not None)
        full = [like.new_full((T, b, C), math.nan) for b in sizes]
        for f, h in zip(full, hs, strict=True):
            if h is not None:
                f[: h.shape[0], :, : h.shape[2]] = h
        out.append((key[0], torch.cat(full, 1)))
    return out


def _cat_basis(bases) -> RBFBasis:
    return RBFBasis(torch.cat([b.centres for b in bases]), torch.cat([b.width for b in bases]))


def _concat_fits(fits: list) -> tuple:
    """The results of :meth:`Trainer._fit` on consecutive parts of a batch as one result."""
    ns_models, cms, Uns, infos = zip(*fits, strict=True)
    ns = None
    if ns_models[0] is not None:
        ns = NullSpaceComponent(
            _cat_basis([m.basis for m in ns_models]),
            torch.cat([m.weight.detach() for m in ns_models]),
            torch.cat([m.scale for m in ns_models]),
        )
    S = max(len(c.weights) for c in cms)
    weights = []
    for s in range(S):
        like = next(c.weights[s] for c in cms if len(c.weights) > s).detach()
        pad = lambda c: like.new_zeros(len(c.active), *like.shape[1:])  # noqa: E731, B023
        weights.append(torch.cat([c.weights[s].detach() if len(c.weights) > s else pad(c) for c in cms]))
    active = torch.cat([_pad_rows(c.active, S, False) for c in cms])
    cm = ConstraintModel(_cat_basis([c.basis for c in cms]), weights, active, cms[0].row_dim, cms[0].features)
    i0 = infos[0]
    cat = lambda name: None if getattr(i0, name) is None else torch.cat([getattr(i, name) for i in infos])  # noqa: E731
    info = TrainInfo(
        cat("eq10"),
        cat("ns_cost"),
        i0.ns_basis,
        i0.constraint_basis,
        torch.cat([_pad_rows(i.row_kind, S) for i in infos]),
        _merge_logs([i.log for i in infos], [c.active.shape[0] for c in cms]),
        cat("choice"),
        cat("row_ridge"),
        cat("refined"),
    )
    return ns, cm, torch.cat(Uns), info


def _held_out_eq6(beta: Tensor, U: Tensor, W: Tensor, val: Tensor) -> Tensor:
    """Mean eq. (6) residual ``(B,)`` of ``u_ns = beta W`` on the points weighted by ``val``
    (``inf`` where it is not finite)."""
    r = NullSpaceResidual(U)(beta @ W, slice(None))[..., 0]
    return torch.nan_to_num((r.square() * val).sum(-1) / val.sum(-1).clamp_min(1), nan=math.inf)


def _energy(beta: Tensor, W: Tensor, w: Tensor) -> Tensor:
    """``sum_n w_n ||u_ns(x_n)||^2`` ``(B,)`` of ``u_ns = beta W``."""
    return ((beta @ W).square().sum(-1) * w).sum(-1)


def _lose_collapsed(score: Tensor, energy: Tensor) -> Tensor:
    """``score (B, K)`` of step-1 candidates with ``inf`` for fits that collapsed towards the
    trivial minimiser ``u_ns -> 0`` (under a quarter of the median candidate's energy), unless
    every candidate of the problem did."""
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


class Trainer:
    """Learns ``u_ns`` by eq. (6), then constraint rows one at a time (Alg. 2, or Alg. 1 when
    candidate rows ``features`` are given) while eq. (10) falls (§III-C).

    Args:
        ns_basis: RBFs of ``u_ns`` (int or ``"auto"``: chosen by held-out eq. (6)).
        ns_width: RBF width of ``u_ns`` as a factor of the mean distance between centres, or
            ``"auto"`` (per problem, by held-out eq. (6) among :data:`NS_WIDTHS`).
        constraint_basis: RBFs of each row's angles (int, ``1`` = state-independent rows, or
            ``"auto"``).
        constraint_width: RBF width of the row angles as a factor of the mean distance
            between centres (the paper's choice: 1).
        centres: ``"auto"``, ``"grid"``, ``"cells"`` or ``"kmeans"`` (see :meth:`RBFBasis.fit`).
        max_rank: most rows to try (default: ``Q``, or ``min(R, Q)`` with features).
        objective: ``"eq8"`` (default; eq. 12 with features) or ``"eq10"`` to fit rows; the
            rank is always chosen by eq. (10). Eq. (8) is Algorithm 2's: with eq. (10) the best
            *single* row of a rank-2 constraint follows the data's task motion, which is not a
            smooth function of the state (planar arm, true u_ns: NPPE 2.2 against 2e-5).
        row_model: ``"auto"`` picks, per problem, constant, "mixed" or state-dependent rows by
            held-out eq. (10) (see :meth:`_choose_rows`); ``"constant"``, ``"mixed"`` (rows
            constant except the last kept one) or ``"rbf"`` force one.
        row_ridge: weight ``r`` of the penalty ``r N sum ||W - mean W||^2`` pulling the RBF
            weights of state-dependent row angles towards a constant, or ``"auto"``: per problem,
            the one of :data:`AUTO_ROW_RIDGES` whose rows give the lower held-out eq. (10)
            (each state-dependent row model is grown once per ridge on the training split).
        row_select_ratio, mixed_select_ratio: thresholds of :meth:`_choose_rows`.
        solver: ``"lm"`` (batched Levenberg–Marquardt, default) or ``"lbfgs"``.
        ns_restarts, row_restarts: starts per optimisation (the best is kept).
        rank_rel_tol, rank_abs_tol: a row is kept only if it lowers eq. (10) by more than
            ``rank_rel_tol`` of its current value *and* ``rank_abs_tol`` of ``sum ||u||^2``.
        max_iter: iteration bound of every solve.
        select_iter: iteration bound of the step-1 fits that only rank candidates.
        select_keep: ``None`` (default): every step-1 candidate gets ``select_iter`` iterations.
            An int ``k``: successive halving — all get ``select_iter // 3``, then only each
            problem's ``k`` best by held-out eq. (6) continue to ``select_iter`` (the others
            cannot win). See ``experiments/step1_budget.py`` for what it saves and costs.
        select_points: model selection (step-1 width and start, row model) uses a seeded
            subsample of this many points (whole groups) when ``N`` is larger; final fits use
            all points (see :meth:`_selection_points`). ``None``: always all points. Keep it
            large against the basis (state-dependent toy, 36 RBFs: 300 points are as good as
            1 200; 150 are not).
        polish_iter: iteration bound of those final fits of the rows on all points.
        ns_folds: ``1`` (one split with ``val_frac`` held out) or the number of folds of the
            cross-validation that ranks step-1 candidates.
        groups: optional ``(N,)`` integer labels (e.g. the trajectory of each point): the
            held-out points of every model selection are then whole groups. Use it for
            trajectory data: neighbours in time look alike, so a random split rewards fits of
            ``u`` itself as ``u_ns`` (planar arm, (z, psi): test NNCE 5.2e-2 random, see README).
        seed: seeds k-means, restarts and the validation split.
        progress: show tqdm bars: rank steps and the iterations of every LM solve.
        refine: ``"none"`` (default: Algorithm 2 as written) or ``"eq10"``: after the rank is
            chosen, every problem whose kept rows are all constant (Alg. 2, ``u_ns`` learnt by
            step 1, rank between 1 and ``Q - 1``) is refitted by minimising eq. (10) *jointly*
            over ``u_ns = W^T beta`` (the same number of RBFs) and the constant ``A``, in closed
            form; the RBF width and placement come from leave-one-out eq. (10) (see
            :meth:`_refine_eq10`). ``train_info.refined`` says which problems were refitted.
        workers: threads that share a batch of problems, each running whole solves on its part
            with one torch thread (see :meth:`_fit_split`); ``"auto"``: on the CPU, torch's
            intra-op thread count (``torch.get_num_threads()``) for batches of at least
            :data:`SPLIT_MIN_PROBLEMS` problems per thread, else ``1``: one batched solve using
            torch's threads. Torch's thread count is lowered for the call and restored after.
    """

    def __init__(
        self,
        ns_basis: int | str = 16,
        ns_width: float | str = "auto",
        constraint_basis: int | str = 16,
        constraint_width: float = 1.0,
        centres: str = "auto",
        max_rank: int | None = None,
        objective: str = "eq8",
        row_model: str = "auto",
        row_ridge: float | str = 0.0,
        row_select_ratio: float = 1e-3,
        mixed_select_ratio: float = 0.1,
        solver: str = "lm",
        ns_restarts: int = 2,
        row_restarts: int = 4,
        rank_rel_tol: float = 1e-2,
        rank_abs_tol: float = 1e-7,
        val_frac: float = 0.2,
        max_iter: int = 100,
        select_iter: int = 30,
        select_keep: int | None = None,
        select_points: int | None = 2500,
        polish_iter: int = 20,
        ns_folds: int = 1,
        seed: int = 0,
        groups: Tensor | None = None,
        progress: bool = False,
        writer=None,
        workers: int | str = "auto",
        refine: str = "none",
    ):
        self.ns_basis = ns_basis
        self.ns_width = ns_width
        self.constraint_basis = constraint_basis
        self.constraint_width = constraint_width
        self.centres = centres
        self.max_rank = max_rank
        self.objective = objective
        self.row_model = row_model
        if isinstance(row_ridge, str):
            ok = row_ridge == "auto"
        else:
            ok = not isinstance(row_ridge, bool) and isinstance(row_ridge, numbers.Real) and row_ridge >= 0
        if not ok:
            raise ValueError(f"row_ridge must be a number >= 0 or 'auto', got {row_ridge!r}")
        self.row_ridge = row_ridge
        self._ridges: Tensor | None = None  # per-problem row ridges while row_ridge="auto" fits
        self.row_select_ratio = row_select_ratio
        self.mixed_select_ratio = mixed_select_ratio
        self.solver = solver
        self.ns_restarts = ns_restarts
        self.row_restarts = row_restarts
        self.rank_rel_tol = rank_rel_tol
        self.rank_abs_tol = rank_abs_tol
        self.val_frac = val_frac
        self.max_iter = max_iter
        if select_keep is not None and (
            isinstance(select_keep, bool) or not isinstance(select_keep, numbers.Integral) or select_keep < 1
        ):
            raise ValueError(f"select_keep must be a positive int or None, got {select_keep!r}")
        self.select_iter = select_iter
        self.select_keep = select_keep
        self.select_points = select_points
        self.polish_iter = polish_iter
        self.ns_folds = ns_folds
        self.seed = seed
        self.groups = groups
        self.progress = progress
        self.writer = writer
        if workers != "auto" and (
            isinstance(workers, bool) or not isinstance(workers, numbers.Integral) or workers < 1
        ):
            raise ValueError(f"workers must be a positive int or 'auto', got {workers!r}")
        self.workers = workers
        if refine not in REFINES:
            raise ValueError(f"refine must be one of {REFINES}, got {refine!r}")
        self.refine = refine
        self._trace: list | None = None  # (tag, history) of row solves, while logging
        self._problems: Tensor | None = None  # the problems of a solve on a subset (for _trace)
        self._n_problems = 0
        self._label, self._grow_kind = "rows", ""
        self._bars = False  # iteration bars on (the final fits)

    def _selection_points(self, N: int, device) -> Tensor | None:
        """Indices of the points that model selection uses (``None``: all of them).

        Above ``select_points`` points, the choices of step 1 (RBF width and start) and of the
        row model are made on a seeded subsample — whole ``groups`` when given, so that
        validation still holds out whole trajectories — and only the final fits use every
        point: selection then costs the same at any ``N`` and training stays linear in ``N``.
        """
        if self.select_points is None or N <= self.select_points:
            return None
        g = torch.Generator().manual_seed(self.seed + 104729)
        if self.groups is None:
            idx = torch.randperm(N, generator=g)[: self.select_points]
        else:
            ids, inv, counts = torch.unique(self.groups, return_inverse=True, return_counts=True)
            order = torch.randperm(len(ids), generator=g)
            n_groups = int((counts[order].cumsum(0) < self.select_points).sum()) + 1
            n_groups = max(2, min(n_groups, len(ids)))
            chosen = torch.zeros(len(ids), dtype=torch.bool)
            chosen[order[:n_groups]] = True
            idx = chosen[inv].nonzero().squeeze(1)
        return idx.sort().values.to(device)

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

    def _ns_solve(
        self, beta: Tensor, Un: Tensor, W0: Tensor, weight: Tensor | None, max_iter=None, bar: bool = False
    ):
        """Eq. (6) by the chosen solver for ``B`` problems from ``W0 (B, M, Q)``.

        The solve runs in whitened features ``beta T`` (``T = V S^-1`` from the SVD of the
        weighted ``beta``): wide normalised RBFs are nearly collinear (condition numbers up to
        1e8 on the toy), and whitening cut the LM iterations 3-5x and found better minima.
        """
        T, Tinv = _whitening(beta, weight)
        prob = BasisLeastSquares(beta @ T, NullSpaceResidual(Un), Un.shape[-1], weight)
        desc = "step 1 (eq. 6)" if bar else None
        W, info = solve(prob, Tinv @ W0, self.solver, **self._solve_kw(max_iter, desc))
        return T @ W, info

    def _solve_kw(self, max_iter, desc: str | None) -> dict:
        """Solver options; an iteration bar (``progress``) only for the final fits, not for
        the many model-selection solves."""
        kw = {"max_iter": max_iter or self.max_iter}
        if desc and self.progress and self.solver == "lm":
            kw["progress"] = desc
        return kw

    def _step1(self, X: Tensor, Un: Tensor, M: int, sub: Tensor | None = None, polish: bool = True):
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

        With ``sub`` (point indices, see :meth:`_selection_points`) the candidates are fitted
        and ranked on those points only; the polish always uses all points. ``polish=False``
        returns after ranking (weights and costs of the subsample fit, info ``None``).

        Returns the basis (widths chosen per problem), weights ``(B, M, Q)``, the final
        eq. (6) cost ``(B,)``, the solver info of the polish and the held-out score ``(B,)``.
        """
        # with a subsample, k-means runs on it too (the centres of a 1e5-point arm set: 5 s)
        base = RBFBasis.fit(X if sub is None else X[:, sub], M, self.centres, seed=self.seed)
        Xa, Ua = X, Un
        groups = self.groups
        if sub is not None:
            X, Un = X[:, sub], Un[:, sub]
            groups = None if groups is None else groups[sub.cpu()]
        B, N, Q = Un.shape
        factors_list = NS_WIDTHS if self.ns_width == "auto" else (float(self.ns_width),)
        C, R = len(factors_list), max(1, self.ns_restarts)
        factors = torch.tensor(factors_list, dtype=X.dtype, device=X.device)
        rep = lambda t, k: t.repeat_interleave(k, dim=0)  # noqa: E731
        cand = RBFBasis(rep(base.centres, C), rep(base.width, C) * factors.repeat(B))
        Xc, Uc = rep(X, C), rep(Un, C)
        beta = cand(Xc)  # (B*C, N, M)
        Ws, scores, energies = [], [], []
        for tr, va in _folds(B, N, self.ns_folds, self.val_frac, self.seed, Un, groups):
            trc = rep(tr, C)
            _, W0 = self._ns_starts(beta, Uc, trc, R)
            Rs = W0.shape[1]
            bR, UR, tR, vr = rep(beta, Rs), rep(Uc, Rs), rep(trc, Rs), rep(rep(va, C), Rs)

            # Ranking the candidates needs no tight convergence: the winner is polished below.
            keep = self.select_keep
            halving = keep is not None and keep < C * Rs and self.select_iter >= 3
            it1 = self.select_iter // 3 if halving else self.select_iter
            W, _ = self._ns_solve(bR, UR, W0.reshape(B * C * Rs, M, Q), tR, it1)
            sc = _held_out_eq6(bR, UR, W, vr)
            if halving:  # successive halving: only each problem's `keep` best go on
                rank_sc = _lose_collapsed(sc.view(B, C * Rs), _energy(bR, W, tR).view(B, C * Rs))
                top = rank_sc.topk(keep, dim=1, largest=False).indices
                idx = (torch.arange(B, device=top.device)[:, None] * (C * Rs) + top).flatten()
                W_top, _ = self._ns_solve(bR[idx], UR[idx], W[idx], tR[idx], self.select_iter - it1)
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
        basis = RBFBasis(base.centres, base.width * factors[best // R])
        if not polish:
            return basis, W_best, score[ar, best], None, score[ar, best]
        # from a subsample fit, the polish starts close: polish_iter bounds it
        W_fin, info = self._ns_solve(
            basis(Xa), Ua, W_best, None, None if sub is None else self.polish_iter, bar=True
        )
        return basis, W_fin, info.cost, info, score[ar, best]

    def _ns_auto_size(self, X: Tensor, Un: Tensor) -> int:
        """``ns_basis="auto"``: the smallest size within 5 % of the best held-out eq. (6)."""
        P = X.shape[-1]
        sizes = AUTO_GRID_SIZES if P <= 2 else AUTO_KMEANS_SIZES
        N = X.shape[1]
        sizes = [m for m in sizes if m <= max(1, N // 4)] or [min(sizes[0], N)]
        sub = self._selection_points(N, X.device)
        scores = torch.stack([self._step1(X, Un, m, sub, polish=False)[-1].mean() for m in sizes])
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
        dirs = torch.stack(cands, dim=1)  # (B, C, R)
        if prev.shape[-2]:
            # Into the complement of the earlier rows (mean projector over points): a start in
            # their span gives a vanishing row (e.g. the axis of the first Alg. 1 row).
            Pm = (eye - prev.transpose(-1, -2) @ prev).mean(1)  # (B, R, R)
            proj = dirs @ Pm
            n = proj.norm(dim=-1, keepdim=True)
            dirs = torch.where(n > 1e-3, proj / n.clamp_min(1e-300), dirs)
        return dirs

    def _row_solve(self, beta, Uns, Uts, prev, Phi, W0, weight, ridge, max_iter=None):
        """One batched solve of a row; ``W0 (B*C, M, R-1)`` for ``C`` starts per problem."""
        B = Uns.shape[0]
        C = W0.shape[0] // B
        rep = lambda t: None if t is None else t.repeat_interleave(C, dim=0)  # noqa: E731
        res = RowResidual(rep(prev), rep(Uns), rep(Uts), rep(Phi), self.objective)
        if isinstance(ridge, Tensor):
            ridge = rep(ridge)
        prob = BasisLeastSquares(rep(beta), res, W0.shape[-1], rep(weight), ridge)
        desc = self._label if self._trace is not None or self._bars else None
        W, info = solve(prob, W0, self.solver, **self._solve_kw(max_iter, desc))
        if self._trace is not None:
            kind = "constant" if beta.shape[-1] == 1 else "rbf"
            hist = torch.stack(info.history).view(-1, B, C)
            if self._problems is not None:  # a solve on some problems: the others NaN (not logged)
                full = hist.new_full((hist.shape[0], self._n_problems, C), math.nan)
                hist = full.index_copy(1, self._problems.to(hist.device), hist)
            self._trace.append((f"{self._label}/{kind}", hist))
        cost = torch.nan_to_num(info.cost.view(B, C), nan=math.inf)
        if prev.shape[-2]:
            # A fit whose angles fall into the span of the earlier rows makes the new row
            # vanish (a zero row adds no eq. 8/12 cost): no row at all, so it never wins.
            a = angles_to_unit(rep(beta) @ W)
            p = a - torch.einsum("bnsr,bns->bnr", rep(prev), torch.einsum("bnsr,bnr->bns", rep(prev), a))
            short = (p.norm(dim=-1).amin(-1) < 1e-3).view(B, C)
            cost = torch.where(short & ~short.all(1, keepdim=True), math.inf, cost)
        best = cost.argmin(1)
        ar = torch.arange(B, device=best.device)
        return W.view(B, C, *W.shape[1:])[ar, best], cost[ar, best]

    def _row_cost(self, beta, W, Uns, Uts, prev, Phi, weight):
        """Eq. (10) after adding the row ``W`` (per problem, weighted points)."""
        res = RowResidual(prev, Uns, Uts, Phi, "eq10")
        r = res(beta @ W, slice(None))
        return (r.square().sum(-1) * weight).sum(-1)

    def _fit_row(self, beta_c, Uns, Uts, prev, Phi, R, kind, weight):
        """Fit row ``s`` of every problem, ``kind`` ``"constant"`` or ``"rbf"`` (started from
        the constant fit), on points weighted by ``weight (B, N)`` (``None``: all); returns
        weights ``(B, M, R-1)``."""
        B, N, _ = Uns.shape
        K = R - 1
        M = beta_c.shape[-1]
        if prev.shape[-2] == R - 1:  # the last row is determined: nothing to fit
            return Uns.new_zeros(B, M, K)
        ones = Uns.new_ones(B, N, 1)
        dirs = self._const_inits(Uns, Uts, prev, Phi, R, self.row_restarts)  # (B, C, R)
        C = dirs.shape[1]
        # Starts inside the complement of the earlier rows (their mean over points).
        th0 = unit_to_angles(dirs).reshape(B * C, 1, K)
        W_c, _ = self._row_solve(ones, Uns, Uts, prev, Phi, th0, weight, 0.0)
        W_const = W_c.expand(B, M, K).clone()
        if kind == "constant" or M == 1 or K == 0:
            return W_const
        return self._fit_row_rbf(beta_c, Uns, Uts, prev, Phi, W_const, weight)

    def _fit_row_rbf(self, beta_c, Uns, Uts, prev, Phi, W_const, weight):
        """The state-dependent row, started from the constant fit ``W_const (B, M, R-1)``."""
        if beta_c.shape[-1] == 1:
            return W_const
        W_r, _ = self._row_solve(beta_c, Uns, Uts, prev, Phi, W_const, weight, self._ridge(Uns.shape[1]))
        return W_r

    def _ridge(self, N: int) -> float | Tensor:
        """The ridge weight (times ``N``) of a state-dependent row solve on the problems being
        solved (``self._problems``, see :meth:`_solving`): ``(B',)`` per problem while
        ``row_ridge="auto"`` has chosen, a float where all are equal (the plain solve)."""
        if self._ridges is None:
            return self.row_ridge * N
        r = self._ridges if self._problems is None else self._ridges[self._problems.to(self._ridges.device)]
        if bool((r == r[0]).all()):
            return float(r[0]) * N
        return r * N

    def _grow(self, beta_c, Uns, Uts, Phi, R, S_max, kind, weight=None, eval_weight=None, full=False):
        """Rows of one row model, greedily while eq. (10) falls (Alg. 1/2 with §III-C).

        A row is kept only if it lowers eq. (10) (on the points of ``weight``) by more than
        ``rank_rel_tol`` of its current value and ``rank_abs_tol`` of ``sum ||u||^2``: a
        relative test is scale-free, and the absolute floor stops rows that only fit round-off
        once eq. (10) is ~0 (u = A^+ b exactly). With ``objective="eq8"`` the last kept row is
        then refitted by eq. (10) (see :meth:`_refine_last_rows`), and a rejected first row is
        tried once more as fitted by eq. (10) before rank 0 is claimed (:meth:`_retry_first_row`).

        Returns a dict: ``weights`` (per row ``(B, M, R-1)``), ``active`` ``(B, S)``, ``E``
        (eq. 10 at ranks ``0..S``, ``(B, S+1)``, all points) and ``val`` (eq. 10 of the kept
        rows on ``eval_weight``, ``(B,)``, and ``V``, the same at every rank fitted, ``(B, S+1)``;
        ``None`` without it). ``full``: fit all ``S_max`` rows even after every problem stopped
        (the rank is still the greedy one).
        """
        B, N, Q = Uns.shape
        w = weight if weight is not None else Uns.new_ones(B, N)
        prev = Uns.new_zeros(B, N, 0, R)
        energy = ((Uns + Uts).square().sum(-1) * w).sum(-1)
        E_w = [(Uts.square().sum(-1) * w).sum(-1)]
        growing = torch.ones(B, dtype=torch.bool, device=Uns.device)
        weights, active, prevs = [], [], []
        steps = range(S_max)
        if self.progress:
            from tqdm.auto import tqdm

            steps = tqdm(steps, desc=f"rank ({kind} rows)", leave=False)
        self._grow_kind = kind
        rbf_rows = []  # "mixed": the state-dependent fit of every row, kept only as the last
        for s in steps:
            if not (full or bool(growing.any())):
                break
            self._label = f"rows/{kind}/row{s}"
            W_s = self._fit_row(
                beta_c, Uns, Uts, prev, Phi, R, "constant" if kind == "mixed" else kind, weight
            )
            W_t = W_s
            if kind == "mixed" and prev.shape[-2] < R - 1:
                W_t = self._fit_row_rbf(beta_c, Uns, Uts, prev, Phi, W_s, weight)
            rbf_rows.append(W_t)
            E_s = self._row_cost(beta_c, W_t, Uns, Uts, prev, Phi, w)
            keep = growing & self._lowers(E_w[-1], E_s, energy)
            retry = (growing & ~keep).nonzero().squeeze(1)
            if self.objective in ("eq8", "eq12") and s == 0 and R > 1 and retry.numel():
                W_r, W_tr, E_r = self._retry_first_row(retry, kind, beta_c, Uns, Uts, Phi, R, weight, w)
                ok = self._lowers(E_w[-1][retry], E_r, energy[retry])
                j = retry[ok]
                W_s, W_t = W_s.index_copy(0, j, W_r[ok]), W_t.index_copy(0, j, W_tr[ok])
                E_s, keep = E_s.index_copy(0, j, E_r[ok]), keep.index_copy(0, j, ok[ok])
            growing = keep
            weights.append(W_s)
            active.append(keep)
            # eq. (10) of the best constraint of this rank, the base of the next rank's test
            E_w.append(torch.where(keep, E_s, E_w[-1]) if kind == "mixed" else E_s)
            prevs.append(prev)
            prev = append_row(prev, beta_c @ W_s)
        if kind == "mixed" and weights:
            rank = torch.stack(active, 1).sum(1)
            weights = [
                torch.where((rank == s + 1)[:, None, None], rbf_rows[s], W) for s, W in enumerate(weights)
            ]
        if self.objective in ("eq8", "eq12") and weights:
            self._refine_last_rows(
                weights,
                "constant" if kind == "constant" else "rbf",
                active,
                prevs,
                beta_c,
                Uns,
                Uts,
                Phi,
                R,
                weight,
            )
        act = torch.stack(active, 1) if weights else torch.zeros(B, 0, dtype=torch.bool, device=Uns.device)
        # eq. (10) at every rank on all points (and on the evaluation points) after refinement
        ev = eval_weight
        E, V = self._eq10_per_rank(weights, beta_c, Uns, Uts, Phi, R, ev)
        rank = act.sum(1)
        ar = torch.arange(B, device=Uns.device)
        val = V[ar, rank] if ev is not None else None
        return {"weights": weights, "active": act, "E": E, "val": val, "V": V}

    @contextlib.contextmanager
    def _solving(self, problems: Tensor | None, objective: str):
        """Row solves on some ``problems`` (their indices; ``None``: all) by ``objective``,
        until the block ends: the traced histories are logged under those problems."""
        saved = self._problems, self.objective
        self._problems, self.objective = problems, objective
        try:
            yield
        finally:
            self._problems, self.objective = saved

    def _lowers(self, E_prev: Tensor, E_new: Tensor, energy: Tensor) -> Tensor:
        """The rank test of a new row: eq. (10) falls by more than ``rank_rel_tol`` of its
        value and ``rank_abs_tol`` of ``sum ||u||^2`` (see :meth:`_grow`)."""
        drop = E_prev - E_new
        return (drop > self.rank_rel_tol * E_prev) & (drop > self.rank_abs_tol * energy)

    def _retry_first_row(self, idx, kind, beta_c, Uns, Uts, Phi, R, weight, w):
        """The first row of problems ``idx`` fitted by eq. (10) itself, for those whose eq. (8)
        (12) row was rejected: rank 0 (no constraint at all) is claimed only if this row does
        not pass the rank test either. Returns its weights (fitted, and as used for the
        test: the RBF refit for "mixed") and eq. (10) ``(len(idx),)``.

        Eq. (8) (12) hardly tells apart the directions of a row space (Fig. 3a: each costs
        ~0), and the one it picks may miss ``u_ts``, so that eq. (10) does not fall although
        the row is real (the arm near a singularity with task-space ``b``: ``u_ts`` along one
        direction, eq. 10 149.9 -> 149.9 with the eq. 8 row, -> 0.033 along ``u_ts``, Alg. 1).
        Only the first row: at later ranks an eq. (10) row also fits the errors of the rows
        before it and would overestimate the rank.
        """
        sub = _subset(idx)
        self._label = f"rows/{kind}/row0/retry_eq10"
        with self._solving(idx, "eq10"):
            args = (sub(Uns), sub(Uts), Uns.new_zeros(idx.numel(), Uns.shape[1], 0, R), sub(Phi))
            W = self._fit_row(beta_c[idx], *args, R, "constant" if kind == "mixed" else kind, sub(weight))
            W_t = self._fit_row_rbf(beta_c[idx], *args, W, sub(weight)) if kind == "mixed" else W
            return W, W_t, self._row_cost(beta_c[idx], W_t, *args, w[idx])

    def _refine_last_rows(self, weights, kind, active_cols, prevs, beta_c, Uns, Uts, Phi, R, weight):
        """Refit each problem's last kept row by eq. (10), given the rows before it.

        Eq. (8) fits the rows (a single row of a rank-2 constraint is ill-posed under eq. 10),
        but once the rank is known the last row is well-posed under eq. (10), which also uses
        ``u_ts`` (state-dependent toy, ns_basis=36: NPPE 6e-4 with eq. 8 rows, 3e-5 refined).
        """
        active = torch.stack(active_cols, 1)
        rank = active.sum(1)
        for s in range(len(weights)):
            idx = (rank == s + 1).nonzero().squeeze(1)
            if idx.numel() == 0 or prevs[s].shape[-2] == R - 1:
                continue
            self._label = f"rows/{self._grow_kind}/row{s}/refine_eq10"
            sub = _subset(idx)
            W0 = weights[s][idx]
            M = W0.shape[1]
            with self._solving(idx, "eq10"):
                if kind == "constant" or M == 1:
                    ones = Uns.new_ones(idx.numel(), Uns.shape[1], 1)
                    Wc, _ = self._row_solve(
                        ones, sub(Uns), sub(Uts), sub(prevs[s]), sub(Phi), W0[:, :1].clone(), sub(weight), 0.0
                    )
                    W_new = Wc.expand_as(W0).clone()
                else:
                    ridge = self._ridge(Uns.shape[1])
                    W_new, _ = self._row_solve(
                        beta_c[idx], sub(Uns), sub(Uts), sub(prevs[s]), sub(Phi), W0, sub(weight), ridge
                    )
            weights[s] = weights[s].index_copy(0, idx, W_new)

    def _choose_rows(self, beta_c, Uns, Uts, Phi, R, S_max, groups=None):
        """``row_model="auto"``: per problem, the row model of the whole constraint (rank
        included) by held-out eq. (10): ``0`` constant rows, ``1`` "mixed" (constant rows, the
        last kept one state-dependent), ``2`` state-dependent rows.

        Each is grown on a training split (whole ``groups`` held out when given) and scored on
        the held-out points. The simpler model is kept unless the richer one's held-out
        eq. (10) is below a fraction of it: ``mixed_select_ratio`` for "mixed" against
        constant rows (compared at the mixed rank, >= 2), then ``row_select_ratio`` for
        state-dependent rows against the best so far (constant rows compared at the same
        rank: one that cannot fit a row at all stops early, and its lower rank is no evidence).
        A mild gain is no evidence: smooth errors of ``u_ns`` are followed by RBF rows and
        generalise to held-out points. Measured held-out ratios (richer / simpler): constant
        toy constraints (Table I) >= 0.012; state-dependent toy 2e-4; planar arm, grouped by
        trajectory, constant Lambda with Jacobian features >= 0.3 (mixed and RBF), A = Lambda J
        without features: mixed 0.008-0.045, RBF against mixed 0.014-3.6. Deciding per
        constraint, not per row: one row of a rank-2 constraint is ill-posed, and its held-out
        eq. (10) says little about the constraint.
        """
        B, N, _ = Uns.shape
        ar = torch.arange(B, device=Uns.device)
        tr, va = _split_masks(B, N, self.val_frac, self.seed + 1, Uns, groups)
        const = self._grow(beta_c, Uns, Uts, Phi, R, S_max, "constant", tr, va, full=True)
        choice = torch.zeros(B, dtype=torch.long, device=Uns.device)
        ridges = Uns.new_zeros(B)
        e_best = const["val"]
        for code, kind in ((1, "mixed"), (2, "rbf")):
            if kind == "mixed" and (S_max < 2 or R <= 2):
                # One row: mixed is state-dependent. R = 2: it can win only at rank 2, where
                # the rows span everything and every row model gives the same N = 0.
                continue
            cand, ridge = self._grow_ridged(beta_c, Uns, Uts, Phi, R, S_max, kind, tr, va)
            # Compare at the candidate's rank: a constant constraint that cannot fit a row at
            # all stops early, and its lower rank is no evidence for it.
            rank = cand["active"].sum(1).clamp(max=const["V"].shape[1] - 1)
            ref = torch.where(choice == 0, const["V"][ar, rank], e_best)
            if kind == "mixed":  # at rank 1 "mixed" is "rbf": let that test decide
                better = (rank >= 2) & (cand["val"] < self.mixed_select_ratio * ref)
            else:
                better = cand["val"] < self.row_select_ratio * ref
            choice = torch.where(better, code, choice)
            e_best = torch.where(better, cand["val"], e_best)
            if ridge is not None:
                ridges = torch.where(better, ridge, ridges)
        if self.row_ridge == "auto":
            self._ridges = ridges
        return choice

    def _grow_ridged(self, beta_c, Uns, Uts, Phi, R, S_max, kind, tr, va):
        """:meth:`_grow` of a state-dependent row model on the training split ``tr``; with
        ``row_ridge="auto"`` once per ridge of :data:`AUTO_ROW_RIDGES`, keeping per problem the
        ridge of the lowest held-out eq. (10) on ``va`` (the first on ties). Returns ``active``
        and ``val`` of the kept fits and the ridges ``(B,)`` (``None`` without ``"auto"``).

        The ridges' grows are one batched grow of copies of the problems (one per ridge) where
        that splits every solve's points into the same chunks as a grow per ridge would: the
        same values, a fraction of the solver calls (a single toy trial: 43 -> 22 iterations).
        """
        if self.row_ridge != "auto":
            return self._grow(beta_c, Uns, Uts, Phi, R, S_max, kind, tr, va), None
        B, N, _ = Uns.shape
        nR = len(AUTO_ROW_RIDGES)
        ridges = [Uns.new_full((B,), r) for r in AUTO_ROW_RIDGES]
        # bound on every solve of the grow: all copies, every start, the row basis
        starts = (1 if Phi is None else R) + self.row_restarts
        if one_chunk(nR * B * starts, N, beta_c.shape[-1], R - 1):
            rep = lambda t: None if t is None else t.repeat(nR, *(1,) * (t.ndim - 1))  # noqa: E731
            self._ridges = torch.cat(ridges)
            both = self._grow(rep(beta_c), rep(Uns), rep(Uts), rep(Phi), R, S_max, kind, rep(tr), rep(va))
            cands = []
            for i in range(nR):
                sl = slice(i * B, (i + 1) * B)
                cand = {k: both[k][sl] for k in ("active", "E", "val")}
                cands.append({**cand, "weights": [W[sl] for W in both["weights"]]})
        else:  # one grow per ridge: a batch of copies would take other chunks of points
            cands = []
            for r in ridges:
                self._ridges = r
                cands.append(self._grow(beta_c, Uns, Uts, Phi, R, S_max, kind, tr, va))
        best, ridge = None, None
        for cand, r in zip(cands, ridges, strict=True):
            if best is None:
                best, ridge = cand, r
                continue
            better = cand["val"] < best["val"]
            val = torch.where(better, cand["val"], best["val"])
            best = {**_merge({0: best, 1: cand}, better.long()), "val": val}
            ridge = torch.where(better, r, ridge)
        self._ridges = ridge
        return best, ridge

    def _constant_closed_form(self, Uns, Uts, S_max):
        """State-independent rows of Alg. 2 in closed form (``constraint_basis=1``).

        For a constant projector ``P = A^+ A`` eq. (10) is ``tr(P D) + tr(C_ts)`` with
        ``D = sum_n u_ns u_ns^T - u_ts u_ts^T``, so the best rank-``S`` row space is spanned by the
        ``S`` eigenvectors of ``D`` with the smallest eigenvalues, and eq. (10) after ``S`` rows
        is ``tr(C_ts) + lambda_1 + ... + lambda_S``: the greedy row-by-row search of Alg. 2 with
        the last row refined by eq. (10) reaches the same optimum (the eigenvectors nest), one
        eigendecomposition instead of restarted LM solves. The rank rule is :meth:`_grow`'s.
        """
        B, N, Q = Uns.shape
        C_ns = Uns.transpose(1, 2) @ Uns
        C_ts = Uts.transpose(1, 2) @ Uts
        vals, vecs = torch.linalg.eigh(C_ns - C_ts)  # ascending
        energy = (Uns + Uts).square().sum((-1, -2))
        E = [C_ts.diagonal(dim1=-2, dim2=-1).sum(-1)]
        growing = torch.ones(B, dtype=torch.bool, device=Uns.device)
        weights, active = [], []
        for s in range(S_max):
            E_s = E[-1] + vals[:, s]
            keep = growing & self._lowers(E[-1], E_s, energy)
            growing = keep
            weights.append(unit_to_angles(vecs[..., s])[:, None, :])  # v_s is orthogonal to v_<s
            active.append(keep)
            E.append(E_s.clamp_min(0))
        act = torch.stack(active, 1) if weights else torch.zeros(B, 0, dtype=torch.bool, device=Uns.device)
        return {"weights": weights, "active": act, "E": torch.stack(E, 1)}

    def _polish_rows(self, weights, active, rbf_row, beta_c, Uns, Uts, Phi, R):
        """Refit the kept rows, in order, on all points from their subsample fits (see
        :meth:`_selection_points`): each by the objective it was fitted with (the last kept
        row by eq. 10, as :meth:`_refine_last_rows`), constant rows staying constant;
        ``polish_iter`` LM iterations bound each refit."""
        B, N, _ = Uns.shape
        rank = active.sum(1)
        prev = Uns.new_zeros(B, N, 0, R)
        out = []
        for s, W_s in enumerate(weights):
            W_new = W_s.clone()
            # A last row of R is determined by the rows before it: nothing to refit.
            pairs = itertools.product((False, True), (False, True)) if prev.shape[-2] < R - 1 else ()
            for last, rbf in pairs:
                m = (rank > s) & ((rank == s + 1) == last) & (rbf_row[:, s] == rbf)
                idx = m.nonzero().squeeze(1)
                if idx.numel() == 0:
                    continue
                self._label = f"rows/polish/row{s}"
                sub = _subset(idx)
                beta = beta_c[idx] if rbf else Uns.new_ones(idx.numel(), N, 1)
                W0 = W_s[idx] if rbf else W_s[idx, :1]
                objective = "eq10" if last and self.objective in ("eq8", "eq12") else self.objective
                with self._solving(idx, objective):
                    ridge = self._ridge(N) if rbf else 0.0
                    W, _ = self._row_solve(
                        beta,
                        sub(Uns),
                        sub(Uts),
                        sub(prev),
                        sub(Phi),
                        W0.clone(),
                        None,
                        ridge,
                        self.polish_iter,
                    )
                W_new[idx] = W if rbf else W.expand(-1, W_s.shape[1], -1)
            out.append(W_new)
            prev = append_row(prev, beta_c @ W_new)
        return out

    def _eq10_per_rank(self, weights, beta_c, Uns, Uts, Phi, R, eval_weight=None):
        """Eq. (10) after ``0..S`` rows ``(B, S + 1)`` on all points and, with ``eval_weight``
        ``(B, N)``, on those points too (else ``None``): one pass over the rows for both."""
        B, N, _ = Uns.shape
        ones = Uns.new_ones(B, N)
        E, V = [Uts.square().sum((-1, -2))], []
        if eval_weight is not None:
            V.append((Uts.square().sum(-1) * eval_weight).sum(-1))
        prev = Uns.new_zeros(B, N, 0, R)
        for W_s in weights:
            E.append(self._row_cost(beta_c, W_s, Uns, Uts, prev, Phi, ones))
            if eval_weight is not None:
                V.append(self._row_cost(beta_c, W_s, Uns, Uts, prev, Phi, eval_weight))
            prev = append_row(prev, beta_c @ W_s)
        return torch.stack(E, 1), (torch.stack(V, 1) if eval_weight is not None else None)

    # ------------------------------------------------------------------ refine="eq10"
    def _refine_candidates(self, X: Tensor, M: int):
        """The bases that ``refine="eq10"`` chooses among, with their features at ``X``:
        :data:`REFINE_WIDTHS` times the mean distance between centres, for the grid and the
        cell-midpoint grid when ``M`` RBFs can form one (``P <= 2``, ``M = k**P``), else for
        step 1's placement. Yields ``(basis, beta)``."""
        P = X.shape[-1]
        grid = P <= 2 and round(M ** (1.0 / P)) ** P == M and self.centres != "kmeans"
        for c in ("grid", "cells") if grid else (self.centres,):
            base = RBFBasis.fit(X, M, c, seed=self.seed)
            # one distance matrix per placement: the widths only rescale it
            unit = length_unit(base.width)[:, None, None]
            d2 = torch.cdist(X / unit, base.centres / unit).square()
            for w in REFINE_WIDTHS:
                cand = RBFBasis(base.centres, base.width * w)
                beta = normalised_gaussians(d2, cand.width, unit)
                yield cand, beta if bool(torch.isfinite(beta).all()) else cand(X)

    @staticmethod
    def _hat_basis(beta: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Orthonormal columns ``Ub (B, N, M)`` of ``beta`` (directions below ``1e-10`` of the
        largest singular value, ``1.2e-5`` in float32, dropped as zero columns) and the SVD
        factors ``S, Vh`` for the least-squares weights. The SVD is that of ``R`` in
        ``beta = Q R`` (Householder: as accurate as an SVD of ``beta``, and faster for these
        tall matrices)."""
        Qf, Rf = torch.linalg.qr(beta)
        Ur, S, Vh = torch.linalg.svd(Rf)
        keep = S > max(1e-10, 100 * torch.finfo(beta.dtype).eps) * S[:, :1]
        return (Qf @ Ur) * keep[:, None, :].to(beta.dtype), torch.where(keep, S, torch.inf), Vh

    def _loo_residuals(self, beta: Tensor, U: Tensor, groups: Tensor | None) -> Tensor:
        """Leave-one-out residuals ``(B, N, Q)`` of the least-squares fit of ``U`` on ``beta``:
        ``r_n / (1 - h_nn)`` (``h`` the hat matrix's diagonal, never formed as ``N x N``); with
        ``groups`` leave-one-group-out, ``r_g + Ub_g (I - Ub_g^T Ub_g)^-1 Ub_g^T r_g``.

        ``Ub``: the ``Q`` of ``beta = Q R``, untruncated — these residuals only rank candidate
        bases (the final fit truncates, :meth:`_hat_basis`). Same choices on Table I as with
        the truncated SVD basis (medians to every printed digit), at half the time."""
        Ub = torch.linalg.qr(beta)[0]
        R = U - Ub @ (Ub.transpose(1, 2) @ U)
        if groups is None:
            h = Ub.square().sum(-1)
            return R / (1 - h).clamp_min(1e-12)[..., None]
        eye = torch.eye(Ub.shape[-1], dtype=U.dtype, device=U.device)
        out = R.clone()
        order = torch.argsort(groups, stable=True)
        counts = torch.unique_consecutive(groups[order], return_counts=True)[1]
        for idx in order.to(U.device).split(counts.tolist()):  # one group at a time: O(B M^2)
            Ug, Rg = Ub[:, idx], R[:, idx]
            # lstsq, not solve: I - Ub_g^T Ub_g is singular when one group holds all the data
            corr = torch.linalg.lstsq(eye - Ug.transpose(1, 2) @ Ug, Ug.transpose(1, 2) @ Rg).solution
            out[:, idx] = Rg + Ug @ corr
        return out

    def _refine_eq10(self, X, Un, Uns, ns_model, cmodel, row_kind, sub):
        """``refine="eq10"``: eq. (10) minimised jointly over ``u_ns`` and a constant ``A``.

        For a constant projector ``N`` (rank ``Q - S``) and ``u_ns = W^T beta``, eq. (10) is
        ``sum_n ||N u_n - u_ns,n||^2`` (``N`` is an orthogonal projector and ``A`` its
        complement), whose minimum over ``W`` is the least-squares fit of ``N u``; what is left,
        ``tr(N U^T (I - H) U N)`` (``H`` the hat matrix of ``beta``), is smallest for ``N``
        spanned by the ``Q - S`` eigenvectors of ``C = U^T (I - H) U`` with the smallest
        eigenvalues — the rows of ``A`` are the other ``S``. A closed form: no eq. (6), no local
        minima. The rank stays the one eq. (10) chose in step 3 (the joint minimum falls
        with every row: all of ``u`` explained as task is eq. 10 = 0). Per problem, the RBF
        width and placement (:meth:`_refine_candidates`) are the ones whose *leave-one-out*
        residuals give the lowest sum of those ``Q - S`` eigenvalues (held-out eq. 10; whole
        groups left out with ``groups``; on the model-selection subsample when ``N`` is
        large). Why: with ``u_ns`` from eq. (6), the row follows eq. (6)'s weakly determined
        rotation of the whole ``u_ns`` field (``results/sinusoidal_span.md``); the joint fit
        does not. ``Uns``: step 1's ``u_ns`` at the points. Returns the refitted ``u_ns``
        there (normalised units) and which problems were refitted; ``ns_model`` and ``cmodel``
        are updated in place.
        """
        B, N, Q = Un.shape
        rank = cmodel.active.sum(1)
        todo = (row_kind == 0).all(1) & (rank >= 1) & (rank < Q)  # all() of no rows is True
        if not bool(todo.any()):
            return Uns, todo
        M = ns_model.basis.num_basis
        Xs, Us = (X, Un) if sub is None else (X[:, sub], Un[:, sub])
        groups = self.groups if sub is None or self.groups is None else self.groups[sub.cpu()]
        k = (Q - rank)[:, None]  # null-space dimension per problem
        low = torch.arange(Q, device=Un.device)[None] < k  # the k smallest eigenvalues
        cands, scores = [], []
        for cand, beta_s in self._refine_candidates(Xs, M):
            R = self._loo_residuals(beta_s, Us, groups)
            ev = torch.linalg.eigvalsh(R.transpose(1, 2) @ R)
            cands.append(cand)
            scores.append(torch.nan_to_num((ev * low).sum(-1), nan=math.inf))
        pick = torch.stack(scores).argmin(0)  # per problem; ties: the first candidate
        ar = torch.arange(B, device=Un.device)
        best_basis = RBFBasis(
            torch.stack([c.centres for c in cands])[pick, ar], torch.stack([c.width for c in cands])[pick, ar]
        )
        # The chosen basis (placed on the selection points, as step 1's) fitted on all points.
        beta = best_basis(X)
        Ub, S, Vh = self._hat_basis(beta)
        R = Un - Ub @ (Ub.transpose(1, 2) @ Un)
        C = R.transpose(1, 2) @ R
        vecs = torch.linalg.eigh(C)[1]  # ascending eigenvalues
        Vn = vecs * low[:, None, :].to(Un.dtype)
        Nproj = Vn @ Vn.transpose(1, 2)  # (B, Q, Q)
        # u_ns: the least-squares fit of N u on beta, W = V S^-1 Ub^T (U N).
        W = Vh.transpose(1, 2) @ ((Ub.transpose(1, 2) @ (Un @ Nproj)) / S[..., None])
        t = todo[:, None, None]
        basis = ns_model.basis
        centres = torch.where(t, best_basis.centres, basis.centres)
        ns_model.basis = RBFBasis(centres, torch.where(todo, best_basis.width, basis.width))
        with torch.no_grad():
            ns_model.weight.copy_(torch.where(t, W, ns_model.weight))
            # rows: the eigenvectors of the S largest eigenvalues, largest first (constant
            # angles: the normalised basis sums to one)
            for s, Ws in enumerate(cmodel.weights):
                theta = unit_to_angles(vecs[:, :, Q - 1 - s])[:, None, :].expand_as(Ws)
                Ws.copy_(torch.where(t & (rank > s)[:, None, None], theta, Ws))
        return torch.where(t, beta @ W, Uns), todo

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
        ``u_ns`` at the training points ``(B, N, Q)`` and a :class:`TrainInfo`. With more than
        one worker (``workers``) the batch is split over threads (:meth:`_fit_split`).
        """
        # Everything that couples the problems or calls user code runs here, once: the
        # features, and the one basis size that ns_basis="auto" picks for the whole batch.
        Phi = features(X) if features is not None else None
        M_ns = 0
        if U_ns is None:
            M_ns = self._ns_auto_size(X, _normalise(U)[0]) if self.ns_basis == "auto" else int(self.ns_basis)
        n = self._n_workers(X)
        if n == 1:
            return self._fit(X, U, Phi, features, U_ns, M_ns)
        return self._fit_split(X, U, Phi, features, U_ns, M_ns, n)

    def _n_workers(self, X: Tensor) -> int:
        """Threads that share the batch: ``workers``, or for ``"auto"`` torch's CPU threads
        when the batch has at least :data:`SPLIT_MIN_PROBLEMS` problems per thread."""
        if self.workers == "auto":
            n = torch.get_num_threads() if X.device.type == "cpu" else 1
            n = n if X.shape[0] >= SPLIT_MIN_PROBLEMS * n else 1
        else:
            n = int(self.workers)
        return max(1, min(n, X.shape[0]))

    def _fit_split(self, X, U, Phi, features, U_ns, M_ns: int, n: int):
        """:meth:`_fit` on ``n`` parts of the batch in ``n`` threads, one torch thread each.

        The problems are independent and every random draw is the same for each problem, so
        each part computes what the whole batch computes for its problems: to the bit while
        every solve fits in one chunk of points (:func:`~torch_constraints.solvers.one_chunk`;
        tested) and parts hold two or more problems; to rounding otherwise (other chunks, or
        torch's single-matrix kernels for a part of one). Algorithm 2's rows on the arm can
        amplify such rounding (``experiments/results/fig5_sensitivity.md``): the committed
        arm results are made with one thread, which never splits. Why threads: a solve is
        thousands of small ops; torch's intra-op threads split each op and wait on one another,
        while parts of the batch run whole solves side by side (``bench.md``: Table I).
        Only the first part shows progress bars.
        """
        parts = torch.arange(X.shape[0], device=X.device).tensor_split(n)
        pick = lambda t, idx: None if t is None else t[idx]  # noqa: E731
        out: list = [None] * n
        errors: list = [None] * n

        def work(i: int, idx: Tensor) -> None:
            try:
                t = copy.copy(self)  # the trainer's per-fit state (traces, ridges) per thread
                t.progress = self.progress and i == 0
                out[i] = t._fit(X[idx], U[idx], pick(Phi, idx), features, pick(U_ns, idx), M_ns)
            except BaseException as e:  # re-raised in the caller's thread
                errors[i] = e

        threads = torch.get_num_threads()
        torch.set_num_threads(max(1, threads // n))
        try:
            pool = [threading.Thread(target=work, args=(i, idx), daemon=True) for i, idx in enumerate(parts)]
            for th in pool:
                th.start()
            for th in pool:
                th.join()
        finally:
            torch.set_num_threads(threads)
        for e in errors:
            if e is not None:
                raise e
        return _concat_fits(out)

    def _fit(self, X, U, Phi, features, U_ns, M_ns: int):
        """:meth:`fit` for one part of the batch (``Phi`` evaluated, ``M_ns`` chosen)."""
        B, N, Q = U.shape
        sub = self._selection_points(N, U.device)
        Un, scale = _normalise(U)
        log: list = []

        # Step 1: u_ns by eq. (6).
        if U_ns is None:
            basis, W, ns_cost, info, _ = self._step1(X, Un, M_ns, sub)
            ns_model = NullSpaceComponent(basis, W, scale)
            Uns = basis(X) @ W
            log.append(("step1/eq6", torch.stack(info.history).view(-1, B, 1)))
        else:
            ns_model, Uns = None, U_ns / scale[:, None, None]
            ns_cost = NullSpaceResidual(Un)(Uns, slice(None)).square().sum((-1, -2))
        Uts = Un - Uns

        # Step 2: rows, greedily, while eq. (10) falls.
        R = Phi.shape[-2] if Phi is not None else Q
        S_max = self.max_rank if self.max_rank is not None else min(R, Q)
        S_max = max(0, min(S_max, R))
        if self.constraint_basis == "auto":
            M_c = 16 if X.shape[-1] <= 2 else 20
        else:
            M_c = int(self.constraint_basis)
        basis_c = RBFBasis.fit(
            X if sub is None else X[:, sub],
            M_c,
            self.centres,
            seed=self.seed,
            width_scale=self.constraint_width,
        )
        beta_c = basis_c(X) if M_c > 1 else Un.new_ones(B, N, 1)
        kinds = ("constant", "mixed", "rbf")

        def pk(t):  # the model-selection points of a per-point tensor
            return t if t is None or sub is None else t[:, sub]

        g_sub = self.groups if sub is None or self.groups is None else self.groups[sub.cpu()]
        self._ridges = Un.new_zeros(B) if self.row_ridge == "auto" else None
        if M_c == 1 or S_max == 0:
            choice = torch.zeros(B, dtype=torch.long, device=U.device)
        elif self.row_model == "auto":
            choice = self._choose_rows(pk(beta_c), pk(Uns), pk(Uts), pk(Phi), R, S_max, g_sub)
        else:
            choice = torch.full((B,), kinds.index(self.row_model), device=U.device)
            if self.row_ridge == "auto" and self.row_model != "constant":
                tr, va = _split_masks(B, pk(Uns).shape[1], self.val_frac, self.seed + 1, Uns, g_sub)
                args = (pk(beta_c), pk(Uns), pk(Uts), pk(Phi), R, S_max, self.row_model, tr, va)
                self._ridges = self._grow_ridged(*args)[1]
        self._trace = [] if self.writer is not None else None
        self._n_problems = B
        self._bars = True
        try:
            if M_c == 1 and Phi is None and self.objective in ("eq8", "eq10"):
                seqs = {0: self._constant_closed_form(Uns, Uts, S_max)}
                sub = None  # exact on all points: nothing to polish
            elif sub is None:
                seqs = {
                    k: self._grow(beta_c, Uns, Uts, Phi, R, S_max, kinds[k]) for k in choice.unique().tolist()
                }
            else:  # rows and rank on the subsample, then every kept row polished on all points
                seqs = {
                    k: self._grow(pk(beta_c), pk(Uns), pk(Uts), pk(Phi), R, S_max, kinds[k])
                    for k in choice.unique().tolist()
                }
            seq = _merge(seqs, choice)
            weights, active = seq["weights"], seq["active"]
            rank = active.sum(1, keepdim=True)
            pos = torch.arange(len(weights), device=U.device)[None]
            rbf_row = (choice[:, None] == 2) | ((choice[:, None] == 1) & (pos == rank - 1))
            if sub is not None and weights:
                weights = self._polish_rows(weights, active, rbf_row, beta_c, Uns, Uts, Phi, R)
                seq["E"] = self._eq10_per_rank(weights, beta_c, Uns, Uts, Phi, R)[0]
            log.extend(self._trace or [])
        finally:
            self._trace, self._bars = None, False
            ridges, self._ridges = self._ridges, None
        eq10 = torch.full((B, S_max + 1), math.nan, dtype=U.dtype, device=U.device)
        eq10[:, : seq["E"].shape[1]] = seq["E"]
        # Drop trailing rows no problem kept.
        n_keep = int(active.sum(1).max()) if weights else 0
        cmodel = ConstraintModel(basis_c, weights[:n_keep], active[:, :n_keep].contiguous(), R, features)
        row_kind = (rbf_row[:, :n_keep] & active[:, :n_keep]).long()
        if ridges is None:
            ridges = Un.new_full((B,), float(self.row_ridge))
        ridges = torch.where((row_kind == 1).any(1), ridges, torch.zeros_like(ridges))
        info = TrainInfo(eq10, ns_cost, M_ns, M_c, row_kind[:, :n_keep], log, choice, ridges)
        if self.refine == "eq10":
            refined = torch.zeros(B, dtype=torch.bool, device=U.device)
            if ns_model is not None and Phi is None:
                Uns, refined = self._refine_eq10(X, Un, Uns, ns_model, cmodel, row_kind, sub)
            info.refined = refined
        return ns_model, cmodel, Uns * scale[:, None, None], info
