"""Steps 2–3 (Alg. 1/2 with §III-C): rows added one at a time while eq. (10) falls.

:class:`Eq10Rule` is the stopping rule; :class:`RankGrowth` grows the rows of one row model,
refits the last kept row by eq. (10), and polishes kept rows on all points after a fit on a
subsample. For state-independent rows of Alg. 2 the whole growth has a closed form
(:meth:`RankGrowth.closed_form`).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import torch
from torch import Tensor

from ..spherical import append_row, unit_to_angles
from .record import Recorder
from .rows import RowData, RowFitter, RowModel

__all__ = ["Eq10Rule", "RankGrowth", "Growth"]


@dataclass(frozen=True)
class Eq10Rule:
    """§III-C's stopping rule: a new row is kept only if it lowers eq. (10) by more than
    ``rel_tol`` of its current value *and* ``abs_tol`` of ``sum ||u||^2``. A relative test is
    scale-free; the absolute floor stops rows that only fit round-off once eq. (10) is ~0
    (``u = A^+ b`` exactly)."""

    rel_tol: float = 1e-2
    abs_tol: float = 1e-7

    def lowers(self, E_prev: Tensor, E_new: Tensor, energy: Tensor) -> Tensor:
        """Per problem: does eq. (10) fall from ``E_prev`` to ``E_new`` by enough?"""
        drop = E_prev - E_new
        return (drop > self.rel_tol * E_prev) & (drop > self.abs_tol * energy)


#: A grown sequence of rows: ``weights`` (per row ``(B, M, R-1)``), ``active (B, S)``, ``E``
#: (eq. 10 at ranks ``0..S`` on all points, ``(B, S+1)``) and, with evaluation weights,
#: ``val`` (eq. 10 of the kept rows there, ``(B,)``) and ``V`` (the same at every rank).
Growth = dict


@dataclass(frozen=True)
class RankGrowth:
    """Greedy row growth by ``objective`` (``"eq8"``/``"eq12"``: Alg. 2/1; ``"eq10"``), the
    rank by :attr:`rule`."""

    fitter: RowFitter
    rule: Eq10Rule
    objective: str = "eq8"
    polish_iter: int = 20

    @property
    def _refits_by_eq10(self) -> bool:
        return self.objective in ("eq8", "eq12")

    def grow(
        self,
        data: RowData,
        S_max: int,
        model: RowModel,
        recorder: Recorder,
        eval_weight: Tensor | None = None,
        full: bool = False,
    ) -> Growth:
        """Rows of one row ``model``, greedily while eq. (10) falls (on the points of
        ``data.weight``). With ``objective="eq8"`` the last kept row is then refitted by
        eq. (10) (:meth:`refine_last_rows`), and a rejected first row is tried once more as
        fitted by eq. (10) before rank 0 is claimed (:meth:`retry_first_row`). ``full``: fit
        all ``S_max`` rows even after every problem stopped (the rank is still the greedy
        one); ``eval_weight (B, N)``: also score eq. (10) on those points."""
        B, N, R = data.B, data.N, data.R
        Uns, Uts, weight = data.Uns, data.Uts, data.weight
        w = weight if weight is not None else Uns.new_ones(B, N)
        prev = Uns.new_zeros(B, N, 0, R)
        energy = ((Uns + Uts).square().sum(-1) * w).sum(-1)
        E_w = [(Uts.square().sum(-1) * w).sum(-1)]
        growing = torch.ones(B, dtype=torch.bool, device=Uns.device)
        weights, active, prevs = [], [], []
        mixed = model.tests_state_dependent
        rbf_rows = []  # "mixed": the state-dependent fit of every row, kept only as the last
        for s in recorder.steps(S_max, f"rank ({model.label} rows)"):
            if not (full or bool(growing.any())):
                break
            label = f"rows/{model.label}/row{s}"
            W_s = self.fitter.fit(data, prev, model.grows_state_dependent, self.objective, label, recorder)
            W_t = W_s
            if mixed and prev.shape[-2] < R - 1:
                W_t = self.fitter.fit(data, prev, True, self.objective, label, recorder, start=W_s)
            rbf_rows.append(W_t)
            E_s = self.fitter.eq10(data, W_t, prev, w)
            keep = growing & self.rule.lowers(E_w[-1], E_s, energy)
            retry = (growing & ~keep).nonzero().squeeze(1)
            if self._refits_by_eq10 and s == 0 and R > 1 and retry.numel():
                W_r, W_tr, E_r = self.retry_first_row(data.subset(retry), model, w[retry], recorder)
                ok = self.rule.lowers(E_w[-1][retry], E_r, energy[retry])
                j = retry[ok]
                W_s, W_t = W_s.index_copy(0, j, W_r[ok]), W_t.index_copy(0, j, W_tr[ok])
                E_s, keep = E_s.index_copy(0, j, E_r[ok]), keep.index_copy(0, j, ok[ok])
            growing = keep
            weights.append(W_s)
            active.append(keep)
            # eq. (10) of the best constraint of this rank, the base of the next rank's test
            E_w.append(torch.where(keep, E_s, E_w[-1]) if mixed else E_s)
            prevs.append(prev)
            prev = append_row(prev, data.beta @ W_s)
        act = torch.stack(active, 1) if weights else torch.zeros(B, 0, dtype=torch.bool, device=Uns.device)
        if mixed and weights:
            rank = act.sum(1)
            weights = [
                torch.where((rank == s + 1)[:, None, None], rbf_rows[s], W) for s, W in enumerate(weights)
            ]
        if self._refits_by_eq10 and weights:
            weights = self.refine_last_rows(data, weights, act, prevs, model, recorder)
        # eq. (10) at every rank on all points (and on the evaluation points) after refinement
        E, V = self.eq10_per_rank(data, weights, eval_weight)
        rank = act.sum(1)
        ar = torch.arange(B, device=Uns.device)
        val = V[ar, rank] if eval_weight is not None else None
        return {"weights": weights, "active": act, "E": E, "val": val, "V": V}

    def retry_first_row(
        self, data: RowData, model: RowModel, w: Tensor, recorder: Recorder
    ) -> tuple[Tensor, Tensor, Tensor]:
        """The first row of the problems of ``data`` fitted by eq. (10) itself, for those whose
        eq. (8) (12) row was rejected: rank 0 (no constraint at all) is claimed only if this
        row does not pass the rank test either. Returns its weights (fitted, and as used for
        the test: the RBF refit for "mixed") and eq. (10) on the points weighted by ``w``.

        Eq. (8) (12) hardly tells apart the directions of a row space (Fig. 3a: each costs
        ~0), and the one it picks may miss ``u_ts``, so that eq. (10) does not fall although
        the row is real (the arm near a singularity with task-space ``b``; design notes,
        "Retry of a rejected first row by eq. (10)"). Only the first row: at later ranks an
        eq. (10) row also fits the errors of the rows before it and would overestimate the
        rank.
        """
        label = f"rows/{model.label}/row0/retry_eq10"
        prev = data.Uns.new_zeros(data.B, data.N, 0, data.R)
        W = self.fitter.fit(data, prev, model.grows_state_dependent, "eq10", label, recorder)
        W_t = W
        if model.tests_state_dependent:
            W_t = self.fitter.fit(data, prev, True, "eq10", label, recorder, start=W)
        return W, W_t, self.fitter.eq10(data, W_t, prev, w)

    def refine_last_rows(
        self,
        data: RowData,
        weights: list[Tensor],
        active: Tensor,
        prevs: list[Tensor],
        model: RowModel,
        recorder,
    ) -> list[Tensor]:
        """Each problem's last kept row refitted by eq. (10), given the rows before it.

        Eq. (8) fits the rows (a single row of a rank-2 constraint is ill-posed under eq. 10),
        but once the rank is known the last row is well-posed under eq. (10), which also uses
        ``u_ts`` (design notes, "Eq. (8) rows, last row refitted by eq. (10)"). Returns the new
        list of row weights."""
        weights = list(weights)
        rank = active.sum(1)
        state_dependent = model.last_row_state_dependent
        for s in range(len(weights)):
            idx = (rank == s + 1).nonzero().squeeze(1)
            if idx.numel() == 0 or prevs[s].shape[-2] == data.R - 1:
                continue
            label = f"rows/{model.label}/row{s}/refine_eq10"
            W0 = weights[s][idx]
            W_new = self.fitter.fit(
                data.subset(idx), prevs[s][idx], state_dependent, "eq10", label, recorder, start=W0
            )
            weights[s] = weights[s].index_copy(0, idx, W_new)
        return weights

    def polish(
        self, data: RowData, weights: list[Tensor], active: Tensor, rbf_row: Tensor, recorder: Recorder
    ) -> list[Tensor]:
        """The kept rows refitted, in order, on all points from their subsample fits: each by
        the objective it was fitted with (the last kept row by eq. 10, as
        :meth:`refine_last_rows`), constant rows staying constant; ``polish_iter`` iterations
        bound each refit. ``rbf_row (B, S)``: which rows are state-dependent."""
        B, N, R = data.B, data.N, data.R
        rank = active.sum(1)
        prev = data.Uns.new_zeros(B, N, 0, R)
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
                objective = "eq10" if last and self._refits_by_eq10 else self.objective
                W_new[idx] = self.fitter.fit(
                    data.subset(idx),
                    prev[idx],
                    rbf,
                    objective,
                    f"rows/polish/row{s}",
                    recorder,
                    start=W_s[idx],
                    max_iter=self.polish_iter,
                )
            out.append(W_new)
            prev = append_row(prev, data.beta @ W_new)
        return out

    def eq10_per_rank(
        self, data: RowData, weights: list[Tensor], eval_weight: Tensor | None = None
    ) -> tuple[Tensor, Tensor | None]:
        """Eq. (10) after ``0..S`` rows ``(B, S + 1)`` on all points and, with ``eval_weight``
        ``(B, N)``, on those points too (else ``None``): one pass over the rows for both."""
        B, N = data.B, data.N
        Uts = data.Uts
        ones = Uts.new_ones(B, N)
        E, V = [Uts.square().sum((-1, -2))], []
        if eval_weight is not None:
            V.append((Uts.square().sum(-1) * eval_weight).sum(-1))
        prev = Uts.new_zeros(B, N, 0, data.R)
        for W_s in weights:
            E.append(self.fitter.eq10(data, W_s, prev, ones))
            if eval_weight is not None:
                V.append(self.fitter.eq10(data, W_s, prev, eval_weight))
            prev = append_row(prev, data.beta @ W_s)
        return torch.stack(E, 1), (torch.stack(V, 1) if eval_weight is not None else None)

    def closed_form(self, data: RowData, S_max: int) -> Growth:
        """State-independent rows of Alg. 2 in closed form (``constraint_basis=1``).

        For a constant projector ``P = A^+ A`` eq. (10) is ``tr(P D) + tr(C_ts)`` with
        ``D = sum_n u_ns u_ns^T - u_ts u_ts^T``, so the best rank-``S`` row space is spanned by
        the ``S`` eigenvectors of ``D`` with the smallest eigenvalues, and eq. (10) after ``S``
        rows is ``tr(C_ts) + lambda_1 + ... + lambda_S``: the greedy row-by-row search with the
        last row refined by eq. (10) reaches the same optimum (the eigenvectors nest), one
        eigendecomposition instead of restarted solves (design notes, "Closed-form constant
        rows"). The rank rule is :meth:`grow`'s.
        """
        Uns, Uts = data.Uns, data.Uts
        B = data.B
        C_ns = Uns.transpose(1, 2) @ Uns
        C_ts = Uts.transpose(1, 2) @ Uts
        vals, vecs = torch.linalg.eigh(C_ns - C_ts)  # ascending
        energy = (Uns + Uts).square().sum((-1, -2))
        E = [C_ts.diagonal(dim1=-2, dim2=-1).sum(-1)]
        growing = torch.ones(B, dtype=torch.bool, device=Uns.device)
        weights, active = [], []
        for s in range(S_max):
            E_s = E[-1] + vals[:, s]
            keep = growing & self.rule.lowers(E[-1], E_s, energy)
            growing = keep
            weights.append(unit_to_angles(vecs[..., s])[:, None, :])  # v_s is orthogonal to v_<s
            active.append(keep)
            E.append(E_s.clamp_min(0))
        act = torch.stack(active, 1) if weights else torch.zeros(B, 0, dtype=torch.bool, device=Uns.device)
        return {"weights": weights, "active": act, "E": torch.stack(E, 1)}
