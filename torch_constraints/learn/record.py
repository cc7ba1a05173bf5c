"""What a fit reports: the :class:`Recorder` its stages write to, and the :class:`TrainInfo`
it returns.

One recorder is made per fit (per part of a batch split over threads) and passed to every
stage explicitly: it holds the solver histories for tensorboard and decides which solves show
progress bars. Nothing about a fit is kept in the long-lived :class:`~torch_constraints.Trainer`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Protocol

import torch
from torch import Tensor

from .._progress import bar

__all__ = ["LiveSink", "Recorder", "TrainInfo"]


@dataclass
class TrainInfo:
    """What training did. ``eq10 (B, S_max + 1)``: eq. (10) on the training data after
    ``0..S_max`` rows (normalised units; ``nan`` past the last row tried); ``ns_cost (B,)`` the
    final eq. (6); ``ns_basis`` / ``constraint_basis`` the sizes used; ``row_kind (B, S_max)``
    ``0`` constant, ``1`` state-dependent; ``log`` a list of ``(tag, history)`` with ``history``
    ``(iterations + 1, B, restarts)`` costs of one solve (row solves recorded when the fit is
    logged); ``choice (B,)`` the row model (:class:`~torch_constraints.learn.rows.RowModel`:
    ``0`` constant, ``1`` mixed, ``2`` RBF); ``row_ridge (B,)`` the ridge of each problem's
    state-dependent rows; ``refined (B,)`` whether ``refine="eq10"`` refitted the problem
    (``None``: not asked for); ``method`` the method that made the fit (``"joint"`` or
    ``"paper"``). The joint method also records ``predictability (B, Q)``, the predictability
    spectrum of the constant closed form (:func:`~torch_constraints.learn.constant.predictability_spectrum`;
    ``None`` with candidate rows), ``closed_form (B,)``: the closed form made the fit (it
    explains the data and replaced the paper's rows; with candidate rows: the subset reading
    of :class:`~torch_constraints.learn.subsets.SubsetRows` did), ``heldout (B,)``: the
    state-dependent rows and rank of :class:`~torch_constraints.learn.heldout.HeldOutRows`
    made the fit (held-out eq. 10; ``heldout_share (B, S_max + 1)`` its shares per rank, ``nan``
    where not computed), and ``ambiguous (B,)``: the data do not clearly decide the rank (a
    warning names these problems)."""

    eq10: Tensor
    ns_cost: Tensor
    ns_basis: int
    constraint_basis: int
    row_kind: Tensor
    log: list = field(default_factory=list)
    choice: Tensor | None = None
    row_ridge: Tensor | None = None
    refined: Tensor | None = None
    method: str = "paper"
    predictability: Tensor | None = None
    ambiguous: Tensor | None = None
    closed_form: Tensor | None = None
    heldout: Tensor | None = None
    heldout_share: Tensor | None = None

    #: the fields with one entry per problem (batch dimension first; ``log`` has it second)
    PER_PROBLEM = (
        "eq10",
        "ns_cost",
        "row_kind",
        "choice",
        "row_ridge",
        "refined",
        "predictability",
        "ambiguous",
        "closed_form",
        "heldout",
        "heldout_share",
    )

    def select(self, idx: Tensor) -> TrainInfo:
        """The record of the problems ``idx`` of the batch."""
        fields = {n: getattr(self, n)[idx] for n in self.PER_PROBLEM if getattr(self, n) is not None}
        log = [(tag, h[:, idx.to(h.device)]) for tag, h in self.log]
        return replace(self, log=log, **fields)


class LiveSink(Protocol):
    """Receives solver histories while a fit runs (e.g. :class:`~torch_constraints.monitor.LiveLog`)."""

    def __call__(self, tag: str, history: Tensor) -> None:
        """``history (iterations + 1, B, restarts)`` of the fit's ``B`` problems (``nan`` for
        problems the solve left out)."""

    def part(self, idx: Tensor) -> LiveSink:
        """The sink of a part of the batch: its problem ``i`` is problem ``idx[i]`` here."""


@dataclass(frozen=True)
class Recorder:
    """Where the stages of one fit report.

    Attributes:
        n_problems: ``B`` of the fit: histories of solves on some problems are padded to it.
        progress: show tqdm bars (rank steps always; solver iterations where :attr:`final`).
        final: the fits that make the model (not model selection): their solves show
            iteration bars and, with :attr:`log`, have their histories recorded.
        log: the list that collects ``(tag, history)`` of the final row solves, or ``None``.
        live: where step 1's history and, with :attr:`log`, the final row solves' histories
            also go as each solve ends (a :class:`LiveSink`), or ``None``.
    """

    n_problems: int
    progress: bool = False
    final: bool = False
    log: list | None = None
    live: LiveSink | None = None

    def selection(self) -> Recorder:
        """The recorder of model-selection fits: no histories, no iteration bars."""
        return replace(self, final=False, log=None)

    def finals(self, log: bool) -> Recorder:
        """The recorder of the fits that make the model (``log``: record their histories)."""
        return replace(self, final=True, log=[] if log else None)

    def solver_bar(self, label: str) -> str | None:
        """The description of a solve's iteration bar, or ``None`` for no bar."""
        return label if self.progress and self.final else None

    def steps(self, n: int, desc: str):
        """``range(n)``, shown as a bar with ``progress``."""
        if not self.progress:
            return range(n)
        return bar(range(n), desc=desc)

    def solve(self, tag: str, history: list[Tensor], B: int, C: int, problems: Tensor | None) -> None:
        """Record a row solve's cost history (``C`` starts of ``B`` problems; ``problems``:
        their indices in the fit, ``None`` for all) under ``tag``; others get ``nan``."""
        if self.log is None:
            return
        hist = torch.stack(history).view(-1, B, C)
        if problems is not None:
            full = hist.new_full((hist.shape[0], self.n_problems, C), math.nan)
            hist = full.index_copy(1, problems.to(hist.device), hist)
        self.log.append((tag, hist))
        self.emit(tag, hist)

    def emit(self, tag: str, history: Tensor) -> None:
        """Hand ``history (T, n_problems, C)`` to :attr:`live` (if any)."""
        if self.live is not None:
            self.live(tag, history)
