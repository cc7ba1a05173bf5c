"""One constraint row (§III-D): the row problem, the row models and the one row fit.

A row of ``A`` (Alg. 2), or of the selection ``Lam`` of candidate rows ``Phi`` (Alg. 1), is a
unit vector of spherical angles (eq. 13) ``theta(x) = W^T beta(x)`` placed in the orthogonal
complement of the rows before it. A *constant* row has one angle vector (``beta = 1``); a
*state-dependent* row has RBF angles. Every row is fitted by :meth:`RowFitter.fit`: from
constant starts (closed-form or candidate directions and random restarts), then, for a
state-dependent row, on the RBF basis from the best constant fit; or, for a refit, from given
weights.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from enum import IntEnum

import torch
from torch import Tensor

from ..solvers import BasisLeastSquares, Solver
from ..spherical import angles_to_unit, unit_to_angles
from .record import Recorder
from .residuals import RowResidual

__all__ = ["RowModel", "RowData", "RowFitter"]


class RowModel(IntEnum):
    """The model of a whole constraint's rows (``train_info.choice`` holds these codes), and
    the rules by which :class:`~torch_constraints.learn.rank.RankGrowth` grows it. A new row
    model is a member with its rules here (and, for ``row_model="auto"`` to try it, a place in
    :meth:`~torch_constraints.learn.selection.RowSelection.choose`)."""

    #: every row constant
    CONSTANT = 0
    #: constant rows, the last kept one state-dependent
    MIXED = 1
    #: every row state-dependent
    RBF = 2

    @property
    def label(self) -> str:
        """The option value (``row_model=``) and tensorboard tag of the model."""
        return self.name.lower()

    @classmethod
    def from_label(cls, label: str) -> RowModel:
        return cls[label.upper()]

    @property
    def grows_state_dependent(self) -> bool:
        """Rows are fitted with RBF angles while the rank grows."""
        return self is RowModel.RBF

    @property
    def tests_state_dependent(self) -> bool:
        """Each row, fitted constant, is also refitted with RBF angles; the rank test and, for
        the last kept row, the model use that refit."""
        return self is RowModel.MIXED

    @property
    def last_row_state_dependent(self) -> bool:
        """The last kept row is state-dependent (its eq. 10 refit keeps it so)."""
        return self is not RowModel.CONSTANT

    def state_dependent_rows(self, S: int, rank: Tensor) -> Tensor:
        """Which of ``S`` rows are state-dependent for constraints of ``rank (B,)``: ``(B, S)``."""
        pos = torch.arange(S, device=rank.device)[None]
        if self.grows_state_dependent:
            return torch.ones(rank.shape[0], S, dtype=torch.bool, device=rank.device)
        if self.last_row_state_dependent:
            return pos == rank[:, None] - 1
        return torch.zeros(rank.shape[0], S, dtype=torch.bool, device=rank.device)


@dataclass(frozen=True)
class RowData:
    """What the row fits of ``B`` problems see (all in normalised units).

    Attributes:
        beta: RBF features of the row angles ``(B, N, M)`` (``M = 1``: state-independent).
        Uns, Uts: ``u_ns`` of step 1 and ``u_ts = u - u_ns`` ``(B, N, Q)``.
        Phi: candidate rows ``(B, N, R, Q)`` (Alg. 1) or ``None`` (Alg. 2, ``R = Q``).
        R: the dimension rows live in.
        weight: ``(B, N)`` 0-1 weights of the points a fit uses (a training split), ``None``: all.
        ridge: weight ``r`` of the penalty ``r N sum ||W - mean W||^2`` on state-dependent
            rows: a number (all problems) or ``(B,)`` per problem.
        problems: the indices of these problems in the fit (``None``: all), for the record.
    """

    beta: Tensor
    Uns: Tensor
    Uts: Tensor
    Phi: Tensor | None
    R: int
    weight: Tensor | None = None
    ridge: Tensor | float = 0.0
    problems: Tensor | None = None

    @property
    def B(self) -> int:
        return self.Uns.shape[0]

    @property
    def N(self) -> int:
        return self.Uns.shape[1]

    def subset(self, idx: Tensor) -> RowData:
        """The problems ``idx``."""
        pick = lambda t: None if t is None else t[idx]  # noqa: E731
        ridge = self.ridge[idx] if isinstance(self.ridge, Tensor) else self.ridge
        problems = idx if self.problems is None else self.problems[idx]
        return RowData(
            self.beta[idx],
            self.Uns[idx],
            self.Uts[idx],
            pick(self.Phi),
            self.R,
            pick(self.weight),
            ridge,
            problems,
        )

    def at_points(self, sub: Tensor | None) -> RowData:
        """The points ``sub`` of every problem (``None``: all)."""
        if sub is None:
            return self
        pts = lambda t: None if t is None else t[:, sub]  # noqa: E731
        return replace(
            self,
            beta=self.beta[:, sub],
            Uns=self.Uns[:, sub],
            Uts=self.Uts[:, sub],
            Phi=pts(self.Phi),
            weight=pts(self.weight),
        )

    def ridge_weight(self) -> float | Tensor:
        """The ridge times ``N`` of a state-dependent solve: a number where every problem has
        the same (a plain zero skips the penalty), else ``(B,)``."""
        r = self.ridge
        if not isinstance(r, Tensor):
            return r * self.N
        if bool((r == r[0]).all()):
            return float(r[0]) * self.N
        return r * self.N

    def ones(self) -> Tensor:
        """The constant feature ``(B, N, 1)`` of state-independent rows."""
        return self.Uns.new_ones(self.B, self.N, 1)


@dataclass(frozen=True)
class RowFitter:
    """Fits one row of every problem given the rows before it (``prev (B, N, s, R)``).

    Attributes:
        solver: the least-squares solver.
        restarts: random constant starts besides the closed-form (or candidate) directions.
        max_iter: iteration bound of a solve.
        seed: seeds the random starts.
    """

    solver: Solver
    restarts: int = 4
    max_iter: int = 100
    seed: int = 0

    def constant_starts(self, data: RowData, prev: Tensor, objective: str) -> Tensor:
        """Candidate constant directions ``(B, C, R)`` for the next row."""
        B, R, Uns, Uts, Phi = data.B, data.R, data.Uns, data.Uts, data.Phi
        eye = torch.eye(R, dtype=Uns.dtype, device=Uns.device)
        cands = []
        if Phi is None:
            # Closed form of eq. (10) (or (8)) for a constant row in the complement: top
            # eigenvector of sum_n Pp (u_ts u_ts^T - u_ns u_ns^T) Pp, earlier rows penalised.
            Pp = eye - prev.transpose(-1, -2) @ prev  # (B, N, R, R)
            Dm = -Uns[..., :, None] * Uns[..., None, :]
            if objective == "eq10":
                Dm = Dm + Uts[..., :, None] * Uts[..., None, :]
            S = (Pp @ Dm @ Pp).sum(1)
            kappa = Dm.abs().sum((1, 2, 3)).clamp_min(1.0) * 10
            S = S - kappa[:, None, None] * (eye - Pp).mean(1)
            _, vecs = torch.linalg.eigh(S)
            cands.append(vecs[..., -1])
        else:
            cands.extend(eye[r].expand(B, R) for r in range(R))
        gen = torch.Generator().manual_seed(self.seed + 2 + prev.shape[-2])
        for _ in range(self.restarts):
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

    def solve(
        self,
        data: RowData,
        beta: Tensor,
        prev: Tensor,
        W0: Tensor,
        ridge: float | Tensor,
        objective: str,
        label: str,
        recorder: Recorder,
        weight: Tensor | None,
        max_iter: int | None = None,
    ) -> tuple[Tensor, Tensor]:
        """One batched solve of a row on features ``beta``; ``W0 (B*C, M, R-1)`` holds ``C``
        starts per problem. Returns the best start's weights ``(B, M, R-1)`` and cost ``(B,)``."""
        B = data.B
        C = W0.shape[0] // B
        rep = lambda t: None if t is None else t.repeat_interleave(C, dim=0)  # noqa: E731
        res = RowResidual(rep(prev), rep(data.Uns), rep(data.Uts), rep(data.Phi), objective)
        if isinstance(ridge, Tensor):
            ridge = rep(ridge)
        prob = BasisLeastSquares(rep(beta), res, W0.shape[-1], rep(weight), ridge)
        W, info = self.solver(
            prob, W0, max_iter=max_iter or self.max_iter, progress=recorder.solver_bar(label)
        )
        kind = "constant" if beta.shape[-1] == 1 else "rbf"
        recorder.solve(f"{label}/{kind}", info.history, B, C, data.problems)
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

    def fit(
        self,
        data: RowData,
        prev: Tensor,
        state_dependent: bool,
        objective: str,
        label: str,
        recorder: Recorder,
        start: Tensor | None = None,
        max_iter: int | None = None,
    ) -> Tensor:
        """The next row's weights ``(B, M, R-1)`` by ``objective``, on the points of
        ``data.weight``.

        Without ``start``: the best constant fit from :meth:`constant_starts`, then — for a
        ``state_dependent`` row on a basis of more than one RBF — the RBF fit started from it
        (penalised by ``data.ridge``). With ``start (B, M, R-1)``: one refit from it, constant
        rows staying constant. A row determined by the ones before it (``R - 1`` of them) is
        not fitted (zero weights)."""
        B, R, M = data.B, data.R, data.beta.shape[-1]
        K = R - 1
        if start is not None:
            if state_dependent and M > 1:
                W, _ = self.solve(
                    data,
                    data.beta,
                    prev,
                    start,
                    data.ridge_weight(),
                    objective,
                    label,
                    recorder,
                    data.weight,
                    max_iter,
                )
                return W
            W, _ = self.solve(
                data,
                data.ones(),
                prev,
                start[:, :1].clone(),
                0.0,
                objective,
                label,
                recorder,
                data.weight,
                max_iter,
            )
            return W.expand_as(start).clone()
        if prev.shape[-2] == R - 1:  # the last row is determined: nothing to fit
            return data.Uns.new_zeros(B, M, K)
        dirs = self.constant_starts(data, prev, objective)  # (B, C, R)
        C = dirs.shape[1]
        th0 = unit_to_angles(dirs).reshape(B * C, 1, K)
        W_c, _ = self.solve(data, data.ones(), prev, th0, 0.0, objective, label, recorder, data.weight)
        W_const = W_c.expand(B, M, K).clone()
        if not state_dependent or M == 1 or K == 0:
            return W_const
        return self.fit(data, prev, True, objective, label, recorder, start=W_const)

    @staticmethod
    def eq10(data: RowData, W: Tensor, prev: Tensor, weight: Tensor) -> Tensor:
        """Eq. (10) ``(B,)`` on the points weighted by ``weight (B, N)`` once the row ``W``
        (on ``data.beta``) is added to ``prev``."""
        res = RowResidual(prev, data.Uns, data.Uts, data.Phi, "eq10")
        r = res(data.beta @ W, slice(None))
        return (r.square().sum(-1) * weight).sum(-1)
