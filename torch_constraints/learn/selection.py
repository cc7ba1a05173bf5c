"""Model selection of the rows: the row model (``row_model="auto"``) and the ridge
(``row_ridge="auto"``) per problem, by held-out eq. (10)."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import torch
from torch import Tensor

from ..solvers import one_chunk
from .rank import Growth, RankGrowth
from .record import Recorder
from .rows import RowData, RowModel
from .splits import split_masks

__all__ = ["RowSelection", "merge", "AUTO_ROW_RIDGES"]

#: ridges ``row_ridge="auto"`` chooses between per problem by held-out eq. (10): none, and one
#: that helps Algorithm 2 on the arm but stops fast-turning rows (design notes, "Row ridge (auto)")
AUTO_ROW_RIDGES = (0.0, 1e-4)


def merge(seqs: dict, choice: Tensor) -> Growth:
    """Per problem ``b``, the growth ``seqs[choice[b]]``; shorter sequences are padded with
    inactive rows (eq. 10 ``nan``: not tried)."""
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


#: ``method="joint"``: a state-dependent row model replaces the closed-form constant constraint
#: when its held-out eq. (10) is below this share of the closed form's (design notes, "Null
#: spaces of any dimension (method='joint')")
JOINT_SELECT_RATIO = 0.6


@dataclass(frozen=True)
class RowSelection:
    """Chooses the row model and ridge of every problem.

    Attributes:
        growth: how rows are grown.
        row_ridge: a number (every problem) or ``"auto"`` (:data:`AUTO_ROW_RIDGES`).
        row_select_ratio, mixed_select_ratio: how much lower held-out eq. (10) a richer row
            model must reach to be chosen (see :meth:`choose`).
        val_frac: the held-out share; seed: seeds the split.
        starts: constant starts of a row solve (for the memory bound of batched ridges).
    """

    growth: RankGrowth
    row_ridge: float | str = 0.0
    row_select_ratio: float = 1e-3
    mixed_select_ratio: float = 0.1
    val_frac: float = 0.2
    seed: int = 0

    def split(self, data: RowData, groups: Tensor | None) -> tuple[Tensor, Tensor]:
        """The training and held-out weights ``(B, N)`` of the row-model selection."""
        return split_masks(data.B, data.N, self.val_frac, self.seed + 1, data.Uns, groups)

    def choose(
        self,
        data: RowData,
        S_max: int,
        groups: Tensor | None,
        recorder: Recorder,
        reference: tuple[Tensor, Tensor] | None = None,
    ) -> tuple[Tensor, Tensor | None]:
        """``row_model="auto"``: per problem, the row model of the whole constraint (rank
        included) by held-out eq. (10), and with ``row_ridge="auto"`` the ridge of its
        state-dependent rows (else ``None``).

        Each model is grown on a training split (whole ``groups`` held out when given) and
        scored on the held-out points. The simpler model is kept unless the richer one's
        held-out eq. (10) is below a fraction of it: ``mixed_select_ratio`` for "mixed" against
        constant rows (compared at the mixed rank, >= 2), then ``row_select_ratio`` for
        state-dependent rows against the best so far (constant rows compared at the same
        rank: one that cannot fit a row at all stops early, and its lower rank is no
        evidence). A mild gain is no evidence: smooth errors of ``u_ns`` are followed by RBF
        rows and generalise to held-out points (design notes, "Row model selection thresholds
        (mixed_select_ratio, row_select_ratio)"). Deciding per constraint, not per row: one row
        of a rank-2 constraint is ill-posed, and its held-out eq. (10) says little about the
        constraint.

        ``reference`` (``method="joint"``): ``(eq10 (B,), rank (B,), use (B,))`` of the
        closed-form constant constraint (:class:`~torch_constraints.learn.constant.ConstantRows`,
        its own ``u_ns``) on the same split: where ``use``, it replaces the constant rows
        (:meth:`_joint_rule`); elsewhere the paper's rule decides (:meth:`_paper_rule`).
        """
        B, R = data.B, data.R
        tr, va = self.split(data, groups)
        train = replace(data, weight=tr)
        use = None if reference is None else reference[2]
        paper = use is None or not bool(use.all())
        # the same grows serve both rules (the paper's needs the constant rows too)
        const = self.growth.grow(train, S_max, RowModel.CONSTANT, recorder, va, full=True) if paper else None
        cands = {}
        for model in (RowModel.MIXED, RowModel.RBF):
            if model == RowModel.MIXED and (S_max < 2 or R <= 2):
                # One row: mixed is state-dependent. R = 2: it can win only at rank 2, where
                # the rows span everything and every row model gives the same N = 0.
                continue
            cands[model] = self.grow_ridged(train, S_max, model, va, recorder)
        if paper:
            choice, ridges = self._paper_rule(const, cands, B)
        if use is not None:
            floor = self.growth.rule.abs_tol * va.sum(-1)  # normalised units: mean ||u||^2 = 1
            joint, j_ridges = self._joint_rule(cands, B, floor, *reference[:2])
            choice = joint if not paper else torch.where(use, joint, choice)
            ridges = j_ridges if not paper else torch.where(use, j_ridges, ridges)
        return choice, (ridges if self.row_ridge == "auto" else None)

    def _paper_rule(self, const: Growth, cands: dict, B: int) -> tuple[Tensor, Tensor]:
        """:meth:`choose`'s thresholds (``mixed_select_ratio``, ``row_select_ratio``)."""
        ar = torch.arange(B, device=const["val"].device)
        choice = torch.zeros(B, dtype=torch.long, device=ar.device)
        ridges = const["val"].new_zeros(B)
        e_best = const["val"]
        for model, (cand, ridge) in cands.items():
            # Compare at the candidate's rank: a constant constraint that cannot fit a row at
            # all stops early, and its lower rank is no evidence for it.
            rank = cand["active"].sum(1).clamp(max=const["V"].shape[1] - 1)
            ref = torch.where(choice == 0, const["V"][ar, rank], e_best)
            if model == RowModel.MIXED:  # at rank 1 "mixed" is "rbf": let that test decide
                better = (rank >= 2) & (cand["val"] < self.mixed_select_ratio * ref)
            else:
                better = cand["val"] < self.row_select_ratio * ref
            choice = torch.where(better, int(model), choice)
            e_best = torch.where(better, cand["val"], e_best)
            if ridge is not None:
                ridges = torch.where(better, ridge, ridges)
        return choice, ridges

    def _joint_rule(
        self, cands: dict, B: int, floor: Tensor, e_ref: Tensor, rank_ref: Tensor
    ) -> tuple[Tensor, Tensor]:
        """:meth:`choose` against the closed form: a state-dependent model wins when its
        held-out eq. (10) is below :data:`JOINT_SELECT_RATIO` of the closed form's (and lower by
        ``rank_abs_tol`` per held-out point, ``floor``) with at most as many rows as the closed
        form reads (at least one). Why the rank cap: eq. (10) with step 1's low-energy ``u_ns``
        is small for too many rows, so it does not compare ranks; a reading of none can hide a
        state-dependent task of small motion, which one row may take."""
        cap = rank_ref.clamp(min=1)
        choice = torch.zeros(B, dtype=torch.long, device=e_ref.device)
        ridges = e_ref.new_zeros(B)
        e_best = e_ref
        for model, (cand, ridge) in cands.items():
            rank = cand["active"].sum(1)
            better = (
                (cand["val"] < JOINT_SELECT_RATIO * e_best) & (cand["val"] < e_best - floor) & (rank <= cap)
            )
            choice = torch.where(better, int(model), choice)
            e_best = torch.where(better, cand["val"], e_best)
            if ridge is not None:
                ridges = torch.where(better, ridge, ridges)
        return choice, ridges

    def grow_ridged(
        self, train: RowData, S_max: int, model: RowModel, va: Tensor, recorder: Recorder
    ) -> tuple[Growth, Tensor | None]:
        """:meth:`RankGrowth.grow` of a state-dependent row model on the training split
        (``train.weight``); with ``row_ridge="auto"`` once per ridge of :data:`AUTO_ROW_RIDGES`,
        keeping per problem the ridge of the lowest held-out eq. (10) on ``va`` (the first on
        ties). Returns the kept growth and the ridges ``(B,)`` (``None`` without ``"auto"``).

        The ridges' grows are one batched grow of copies of the problems (one per ridge) where
        that splits every solve's points into the same chunks as a grow per ridge would: the
        same values, fewer solver calls (design notes, "Row ridge (auto)").
        """
        if self.row_ridge != "auto":
            return self.growth.grow(replace(train, ridge=self.row_ridge), S_max, model, recorder, va), None
        B, N, R = train.B, train.N, train.R
        nR = len(AUTO_ROW_RIDGES)
        ridges = [train.Uns.new_full((B,), r) for r in AUTO_ROW_RIDGES]
        # bound on every solve of the grow: all copies, every start, the row basis
        starts = (1 if train.Phi is None else R) + self.growth.fitter.restarts
        if one_chunk(nR * B * starts, N, train.beta.shape[-1], R - 1):
            rep = lambda t: None if t is None else t.repeat(nR, *(1,) * (t.ndim - 1))  # noqa: E731
            copies = RowData(
                rep(train.beta),
                rep(train.Uns),
                rep(train.Uts),
                rep(train.Phi),
                R,
                rep(train.weight),
                torch.cat(ridges),
            )
            both = self.growth.grow(copies, S_max, model, recorder, rep(va))
            cands = []
            for i in range(nR):
                sl = slice(i * B, (i + 1) * B)
                cand = {k: both[k][sl] for k in ("active", "E", "val")}
                cands.append({**cand, "weights": [W[sl] for W in both["weights"]]})
        else:  # one grow per ridge: a batch of copies would take other chunks of points
            cands = [self.growth.grow(replace(train, ridge=r), S_max, model, recorder, va) for r in ridges]
        best, ridge = None, None
        for cand, r in zip(cands, ridges, strict=True):
            if best is None:
                best, ridge = cand, r
                continue
            better = cand["val"] < best["val"]
            val = torch.where(better, cand["val"], best["val"])
            best = {**merge({0: best, 1: cand}, better.long()), "val": val}
            ridge = torch.where(better, r, ridge)
        return best, ridge
