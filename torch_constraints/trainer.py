"""The learning loop: step 1 (eq. 6), then rows and rank (Alg. 1/2 with eq. 10's rule).

:class:`Trainer` holds the options and runs the stages of :mod:`torch_constraints.learn` in
order for ``B`` independent problems at once; every optimisation (restarts included) is one
batched solve. A fit's state lives in the fit (its :class:`~torch_constraints.learn.record.
Recorder` and local tensors), never in the trainer, which can be reused and shared.
"""

from __future__ import annotations

import math
import numbers
import warnings
from collections.abc import Callable
from dataclasses import dataclass, replace

import torch
from torch import Tensor

from .basis import RBFBasis
from .choices import CENTRES, METHODS, OBJECTIVES, REFINES, check_choice
from .learn.constant import EXPLAINED_MAX, ConstantFit, ConstantRows
from .learn.heldout import HeldOutFit, HeldOutRows
from .learn.parallel import Fit, join_fits, n_workers, run_split
from .learn.rank import Eq10Rule, RankGrowth
from .learn.record import LiveSink, Recorder, TrainInfo
from .learn.refine import JointRefit
from .learn.residuals import NullSpaceResidual
from .learn.rows import RowData, RowFitter, RowModel
from .learn.selection import RowSelection, merge
from .learn.splits import ordered_like_trajectories, selection_points, split_masks
from .learn.step1 import Step1, normalise
from .learn.subsets import MAX_SUBSETS, SubsetFit, SubsetRows, n_subsets
from .models import ConstraintModel, NullSpaceComponent
from .objectives import eq10
from .solvers import Solver, make_solver
from .spherical import unit_to_angles

__all__ = ["Trainer", "TrainInfo", "Fit", "AmbiguousRankWarning"]


class AmbiguousRankWarning(UserWarning):
    """The data do not clearly decide the rank of a problem (``train_info.ambiguous``)."""


def _positive_int_or(name: str, value, other: str | None) -> None:
    if value == other and other is not None:
        return
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
        alt = f" or {other!r}" if other is not None else ""
        raise ValueError(f"{name} must be a positive int{alt}, got {value!r}")


@dataclass(frozen=True)
class _Stages:
    """The stage objects of one fit, made from the trainer's options."""

    step1: Step1
    growth: RankGrowth
    selection: RowSelection
    refit: JointRefit
    constant: ConstantRows
    subsets: SubsetRows
    heldout: HeldOutRows


class Trainer:
    """Learns ``u_ns`` by eq. (6), then constraint rows one at a time (Alg. 2, or Alg. 1 when
    candidate rows ``features`` are given) while eq. (10) falls (§III-C).

    Args:
        ns_basis: RBFs of ``u_ns`` (int or ``"auto"``: chosen by held-out eq. 6).
        ns_width: RBF width of ``u_ns`` as a factor of the mean distance between centres, or
            ``"auto"`` (per problem, by held-out eq. 6 among
            :data:`~torch_constraints.learn.step1.NS_WIDTHS`).
        constraint_basis: RBFs of each row's angles (int, ``1`` = state-independent rows, or
            ``"auto"``).
        constraint_width: RBF width of the row angles as a factor of the mean distance
            between centres (the paper's choice: 1).
        centres: ``"auto"``, ``"grid"``, ``"cells"`` or ``"kmeans"`` (see :meth:`RBFBasis.fit`).
        max_rank: most rows to try (default: ``Q``, or ``min(R, Q)`` with features).
        objective: ``"eq8"`` (default; eq. 12 with features) or ``"eq10"`` to fit rows; the
            rank is always chosen by eq. (10). Eq. (8) is Algorithm 2's: with eq. (10) the best
            *single* row of a rank-2 constraint follows the data's task motion, which is not a
            smooth function of the state (design notes, "Eq. (8) rows, last row refitted by
            eq. (10)").
        row_model: ``"auto"`` picks, per problem, constant, "mixed" or state-dependent rows by
            held-out eq. (10) (:meth:`~torch_constraints.learn.selection.RowSelection.choose`);
            ``"constant"``, ``"mixed"`` (rows constant except the last kept one) or ``"rbf"``
            force one.
        row_ridge: weight ``r`` of the penalty ``r N sum ||W - mean W||^2`` pulling the RBF
            weights of state-dependent row angles towards a constant, or ``"auto"``: per
            problem, the one of :data:`~torch_constraints.learn.selection.AUTO_ROW_RIDGES`
            whose rows give the lower held-out eq. (10) (design notes, "Row ridge (auto)").
        row_select_ratio, mixed_select_ratio: thresholds of the row-model choice (design notes,
            "Row model selection thresholds (mixed_select_ratio, row_select_ratio)").
        solver: ``"lm"`` (batched Levenberg–Marquardt, default), ``"lbfgs"``, or a
            :class:`~torch_constraints.solvers.Solver`.
        ns_restarts, row_restarts: starts per optimisation (the best is kept).
        rank_rel_tol, rank_abs_tol: a row is kept only if it lowers eq. (10) by more than
            ``rank_rel_tol`` of its current value *and* ``rank_abs_tol`` of ``sum ||u||^2``
            (:class:`~torch_constraints.learn.rank.Eq10Rule`).
        val_frac: the held-out share of every model selection.
        max_iter: iteration bound of every solve.
        select_iter: iteration bound of the step-1 fits that only rank candidates.
        select_keep: ``None`` (default): every step-1 candidate gets ``select_iter`` iterations.
            An int ``k``: successive halving — all get ``select_iter // 3``, then only each
            problem's ``k`` best by held-out eq. (6) continue to ``select_iter`` (design notes,
            "Step-1 selection budget (select_iter, select_keep)").
        select_points: model selection (step-1 width and start, row model) uses a seeded
            subsample of this many points (whole groups) when ``N`` is larger; final fits use
            all points. ``None``: always all points. Keep it large against the basis (design
            notes, "Subsampled model selection (select_points)").
        polish_iter: iteration bound of those final fits on all points.
        ns_folds: ``1`` (one split with ``val_frac`` held out) or the number of folds of the
            cross-validation that ranks step-1 candidates.
        groups: optional ``(N,)`` integer labels (e.g. the trajectory of each point): the
            held-out points of every model selection are then whole groups. Use it for
            trajectory data: neighbours in time look alike, so a random split rewards fits of
            ``u`` itself as ``u_ns`` (design notes, "Validation by groups"). Without it, problems
            whose states and actions are in trajectory order
            (:func:`~torch_constraints.learn.splits.ordered_like_trajectories`) are flagged
            ambiguous, with a warning that asks for ``groups`` (unless ``u_ns`` is given).
        seed: seeds k-means, restarts and the validation split.
        progress: show tqdm bars: step 1's final solve, rank steps and the iterations of every
            final row solve.
        trace: record the cost history of every final row solve in ``TrainInfo.log`` (for
            tensorboard; step 1's is always recorded).
        workers: threads that share a batch of problems, each running whole solves on its part
            with one torch thread (:mod:`~torch_constraints.learn.parallel`); ``"auto"``: on the
            CPU, torch's intra-op thread count for batches of at least
            :data:`~torch_constraints.learn.parallel.SPLIT_MIN_PROBLEMS` problems per thread,
            else ``1``. Torch's thread count is lowered for the call and restored after (design
            notes, "Threads: splitting a batch").
        method: ``"joint"`` (default) or ``"paper"`` (the steps above as written).
            ``"joint"``: first :class:`~torch_constraints.learn.constant.ConstantRows` — a
            constant constraint, ``u_ns`` and the rank jointly in closed form, right for null
            spaces of any dimension. Where it explains the data
            (:meth:`~torch_constraints.learn.constant.ConstantFit.explains`), the paper's fit
            chooses its row model against it and it replaces constant rows (or more rows than
            it clearly reads); elsewhere the fit is the paper's. Then, where step 1's ``u_ns``
            is in doubt (a null space of two or more dimensions, a small task motion, or a
            closed form that reads no task or explains the data only loosely),
            :class:`~torch_constraints.learn.heldout.HeldOutRows` fits state-dependent rows and
            the rank by held-out eq. (10) with ``u_ns`` eliminated, and replaces the fit where
            its reading is clear (``train_info.heldout``; design notes, "State-dependent rows
            by held-out eq. (10)"). An :class:`AmbiguousRankWarning` when the data do not
            clearly decide the rank (design notes, "Null spaces of any dimension
            (method='joint')"). With candidate rows
            (Alg. 1): :class:`~torch_constraints.learn.subsets.SubsetRows` — the fewest
            candidate rows ``T`` whose ``N_T(x) u`` (eq. 3: ``u_ns`` exactly, given the rows) is
            predictable held out; where that reading is clear it replaces the paper's fit,
            elsewhere the paper's fit stands, its rank flagged ambiguous where its rows leave a
            null space of >= 2 dimensions or keep every candidate (design notes, "Algorithm 1
            by subsets"). With a given ``u_ns`` or ``max_rank=0``
            the paper's steps run as written.
        refine: ``"none"`` (default: Algorithm 2 as written) or ``"eq10"``: after the rank is
            chosen, every problem whose kept rows are all constant (Alg. 2, ``u_ns`` learnt by
            step 1, rank between 1 and ``Q - 1``) is refitted by minimising eq. (10) jointly
            over ``u_ns`` (the same number of RBFs) and the constant ``A``, in closed form
            (:class:`~torch_constraints.learn.refine.JointRefit`; design notes, "Joint refit
            (refine='eq10')"); ``train_info.refined`` says which problems were refitted. An
            option of ``method="paper"``.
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
        solver: str | Solver = "lm",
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
        trace: bool = False,
        workers: int | str = "auto",
        refine: str = "none",
        method: str = "joint",
    ):
        check_choice("method", method, METHODS)
        if method == "joint" and row_ridge == "auto":
            raise ValueError(
                "row_ridge='auto' is a selection of method='paper': pass method='paper' with it, "
                "or give a number"
            )
        if method == "joint" and refine != "none":
            raise ValueError(
                "refine='eq10' is an option of method='paper' (pass method='paper' with it): the "
                "default method='joint' already fits constant rows and u_ns jointly by eq. (10)"
            )
        check_choice("centres", centres, CENTRES)
        check_choice("objective", objective, OBJECTIVES)
        check_choice("row_model", row_model, ("auto", *(m.label for m in RowModel)))
        check_choice("refine", refine, REFINES)
        make_solver(solver)  # checks the name
        if isinstance(row_ridge, str):
            ok = row_ridge == "auto"
        else:
            ok = not isinstance(row_ridge, bool) and isinstance(row_ridge, numbers.Real) and row_ridge >= 0
        if not ok:
            raise ValueError(f"row_ridge must be a number >= 0 or 'auto', got {row_ridge!r}")
        if select_keep is not None:
            _positive_int_or("select_keep", select_keep, None)
        if workers != "auto":
            _positive_int_or("workers", workers, "auto")
        self.ns_basis = ns_basis
        self.ns_width = ns_width
        self.constraint_basis = constraint_basis
        self.constraint_width = constraint_width
        self.centres = centres
        self.max_rank = max_rank
        self.objective = objective
        self.row_model = row_model
        self.row_ridge = row_ridge
        self.row_select_ratio = row_select_ratio
        self.mixed_select_ratio = mixed_select_ratio
        self.solver = solver
        self.ns_restarts = ns_restarts
        self.row_restarts = row_restarts
        self.rank_rel_tol = rank_rel_tol
        self.rank_abs_tol = rank_abs_tol
        self.val_frac = val_frac
        self.max_iter = max_iter
        self.select_iter = select_iter
        self.select_keep = select_keep
        self.select_points = select_points
        self.polish_iter = polish_iter
        self.ns_folds = ns_folds
        self.seed = seed
        self.groups = groups
        self.progress = progress
        self.trace = trace
        self.workers = workers
        self.refine = refine
        self.method = method

    def _stages(self) -> _Stages:
        solver = make_solver(self.solver)
        fitter = RowFitter(solver, self.row_restarts, self.max_iter, self.seed)
        growth = RankGrowth(
            fitter, Eq10Rule(self.rank_rel_tol, self.rank_abs_tol), self.objective, self.polish_iter
        )
        return _Stages(
            Step1(
                solver,
                self.centres,
                self.ns_width,
                self.ns_restarts,
                self.val_frac,
                self.ns_folds,
                self.select_iter,
                self.select_keep,
                self.max_iter,
                self.polish_iter,
                self.seed,
            ),
            growth,
            RowSelection(
                growth,
                self.row_ridge,
                self.row_select_ratio,
                self.mixed_select_ratio,
                self.val_frac,
                self.seed,
            ),
            JointRefit(self.centres, self.seed),
            ConstantRows(self.centres, self.seed),
            SubsetRows(self.centres, self.seed),
            HeldOutRows(self.centres, self.seed),
        )

    def fit(
        self,
        X: Tensor,
        U: Tensor,
        features: Callable[[Tensor], Tensor] | None = None,
        U_ns: Tensor | None = None,
        live: LiveSink | None = None,
    ) -> Fit:
        """Learn from ``X (B, N, P)``, ``U (B, N, Q)`` (optionally candidate rows
        ``features: X (B, N, P) -> (B, N, R, Q)`` and a given ``u_ns`` ``U_ns (B, N, Q)``).

        ``live``: where the solver histories of the fit go as soon as each solve ends
        (:class:`~torch_constraints.learn.record.LiveSink`, e.g. a tensorboard run); they are
        also in ``TrainInfo.log``.

        Returns a :class:`~torch_constraints.learn.parallel.Fit`. With more than one worker
        (``workers``) the batch is split over threads."""
        stages = self._stages()
        # Everything that couples the problems or calls user code runs here, once: the
        # features, and the one basis size that ns_basis="auto" picks for the whole batch.
        Phi = features(X) if features is not None else None
        M_ns = 0
        if U_ns is None:
            if self.ns_basis == "auto":
                sub = selection_points(X.shape[1], self.select_points, self.seed, self.groups, X.device)
                M_ns = stages.step1.auto_size(X, normalise(U)[0], sub, self.groups)
            else:
                M_ns = int(self.ns_basis)
        n = n_workers(self.workers, X)
        # a given u_ns removes eq. (6)'s ambiguity, the joint method's reason: the paper's rows
        fit = self._fit_joint if self.method == "joint" and U_ns is None else self._fit
        # trajectories without groups: held-out points have training neighbours in time
        ordered = ordered_like_trajectories(X, U) if self.groups is None and U_ns is None else None
        if n == 1:
            recorder = Recorder(X.shape[0], self.progress, live=live)
            out = fit(stages, X, U, Phi, features, U_ns, M_ns, recorder)
            return _warn_ambiguous(_flag_ordered(out, ordered), ordered)
        pick = lambda t, idx: None if t is None else t[idx]  # noqa: E731

        def part(i: int, idx: Tensor) -> Fit:  # only the first part shows progress bars
            return fit(
                stages,
                X[idx],
                U[idx],
                pick(Phi, idx),
                features,
                pick(U_ns, idx),
                M_ns,
                Recorder(len(idx), self.progress and i == 0, live=None if live is None else live.part(idx)),
            )

        return _warn_ambiguous(_flag_ordered(run_split(part, X.shape[0], n, X.device), ordered), ordered)

    def _max_rank(self, R: int, Q: int) -> int:
        S_max = self.max_rank if self.max_rank is not None else min(R, Q)
        return max(0, min(S_max, R))

    def _fit(
        self, stages: _Stages, X, U, Phi, features, U_ns, M_ns: int, recorder: Recorder, reference=None
    ) -> Fit:
        """:meth:`fit` for one part of the batch (``Phi`` evaluated, ``M_ns`` chosen)."""
        B, N, Q = U.shape
        sub = selection_points(N, self.select_points, self.seed, self.groups, U.device)
        groups_sub = self.groups if sub is None or self.groups is None else self.groups[sub.cpu()]
        Un, scale = normalise(U)
        log: list = []

        # Step 1: u_ns by eq. (6).
        if U_ns is None:
            f1 = stages.step1.fit(X, Un, M_ns, sub, self.groups, recorder)
            ns_model = NullSpaceComponent(f1.basis, f1.W, scale)
            Uns = f1.basis(X) @ f1.W
            ns_cost = f1.cost
            log.append(("step1/eq6", torch.stack(f1.info.history).view(-1, B, 1)))
            recorder.emit(*log[-1])
        else:
            ns_model, Uns = None, U_ns / scale[:, None, None]
            ns_cost = NullSpaceResidual(Un)(Uns, slice(None)).square().sum((-1, -2))

        # Step 2: the row basis and, per problem, the row model (and ridge).
        R = Phi.shape[-2] if Phi is not None else Q
        S_max = self._max_rank(R, Q)
        M_c, basis_c = self._row_basis(X, sub)
        beta_c = basis_c(X) if M_c > 1 else Un.new_ones(B, N, 1)
        auto_ridge = self.row_ridge == "auto"
        ridges = Un.new_zeros(B) if auto_ridge else None  # per problem, once chosen
        data = RowData(beta_c, Uns, Un - Uns, Phi, R, ridge=self.row_ridge if ridges is None else ridges)
        picked = data.at_points(sub)  # model selection's points
        if M_c == 1 or S_max == 0:
            choice = torch.zeros(B, dtype=torch.long, device=U.device)
        elif self.row_model == "auto":
            choice, chosen = stages.selection.choose(
                picked, S_max, groups_sub, recorder.selection(), reference
            )
            ridges = chosen if chosen is not None else ridges
        else:
            model = RowModel.from_label(self.row_model)
            choice = torch.full((B,), int(model), device=U.device)
            if auto_ridge and model != RowModel.CONSTANT:
                tr, va = stages.selection.split(picked, groups_sub)
                grown = stages.selection.grow_ridged(
                    replace(picked, weight=tr), S_max, model, va, recorder.selection()
                )
                ridges = grown[1]
        if ridges is not None:
            data = replace(data, ridge=ridges)
            picked = data.at_points(sub)

        # Steps 2-3: rows of the chosen model while eq. (10) falls (on the selection points,
        # then polished on all points).
        final = recorder.finals(self.trace)
        growth = stages.growth
        if M_c == 1 and Phi is None and self.objective in ("eq8", "eq10"):
            seqs = {0: growth.closed_form(data, S_max)}
            sub = None  # exact on all points: nothing to polish
        else:
            seqs = {k: growth.grow(picked, S_max, RowModel(k), final) for k in choice.unique().tolist()}
        seq = merge(seqs, choice)
        weights, active = seq["weights"], seq["active"]
        rank = active.sum(1)
        rbf_row = torch.zeros_like(active)
        for k in seqs:
            rbf_row = torch.where(
                (choice == k)[:, None], RowModel(k).state_dependent_rows(len(weights), rank), rbf_row
            )
        E = seq["E"]
        if sub is not None and weights:
            weights = growth.polish(data, weights, active, rbf_row, final)
            E = growth.eq10_per_rank(data, weights)[0]
        log.extend(final.log or [])
        eq10 = torch.full((B, S_max + 1), math.nan, dtype=U.dtype, device=U.device)
        eq10[:, : E.shape[1]] = E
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
                ns_model, cmodel, Uns, refined = stages.refit.refit(
                    X, Un, Uns, ns_model, cmodel, row_kind, sub, self.groups
                )
            info.refined = refined
        return Fit(ns_model, cmodel, Uns * scale[:, None, None], info)

    # ------------------------------------------------------------------ method="joint"
    def _fit_joint(self, stages: _Stages, X, U, Phi, features, U_ns, M_ns: int, recorder: Recorder) -> Fit:
        """:meth:`fit` of ``method="joint"`` for one part of the batch. First the closed form
        (:class:`~torch_constraints.learn.constant.ConstantRows`: a constant constraint,
        ``u_ns`` and the rank jointly, the rank read off the predictability spectrum). Where it
        is exact (:meth:`~torch_constraints.learn.constant.ConstantFit.exact`) it is the fit and
        the paper's steps do not run. Where it otherwise explains the data
        (:meth:`~torch_constraints.learn.constant.ConstantFit.explains`), the
        paper's fit chooses its row model against it, and the closed form replaces the fit if
        the kept rows are all constant (rank 0 included) or more than its clear reading. Where
        it does not, the fit is the paper's, except constant rows of more task dimensions than
        its clear reading: those it replaces, flagged ambiguous. Where the final rows are
        constant and the closed form's own spectrum disputes its reading
        (:meth:`~torch_constraints.learn.constant.ConstantFit.disputed`), the rank is flagged
        ambiguous too. Why: eq. (6) determines ``u_ns`` only for a
        one-dimensional null space, while for a state-dependent constraint step 1's ``u_ns``
        is the better estimate (design notes, "Null spaces of any dimension")."""
        B, N, Q = U.shape
        Un, scale = normalise(U)
        sub = selection_points(N, self.select_points, self.seed, self.groups, U.device)
        S_max = self._max_rank(Q, Q)
        # max_rank=0 asks for step 1 alone (eq. 6 as the paper writes it)
        if Phi is not None and S_max > 0:
            return self._fit_subsets(stages, X, U, Phi, features, M_ns, recorder)
        if S_max == 0:
            fit = self._fit(stages, X, U, Phi, features, U_ns, M_ns, recorder)
            fit.info.method = "joint"
            return fit
        cf = stages.constant.fit(X, Un, self.groups, S_max, sub=sub, progress=recorder.progress)
        exact = cf.exact()
        e, r = exact.nonzero().squeeze(1), (~exact).nonzero().squeeze(1)
        if e.numel() == 0:
            fit = self._fit_joint_paper(stages, X, U, Un, scale, sub, S_max, features, M_ns, recorder, cf)
        else:
            fit = self._closed_form_fit(X[e], Un[e], scale[e], sub, S_max, cf.select(e), features, M_ns)
            if r.numel() > 0:
                live = None if recorder.live is None else recorder.live.part(r)
                part = Recorder(len(r), recorder.progress, live=live)
                fr = self._fit_joint_paper(
                    stages, X[r], U[r], Un[r], scale[r], sub, S_max, features, M_ns, part, cf.select(r)
                )
                fit = _reorder(join_fits([fit, fr]), torch.cat([e, r]))
        return _flag_disputed(fit, cf, S_max)

    def _closed_form_fit(self, X, Un, scale, sub, S_max: int, cf: ConstantFit, features, M_ns: int) -> Fit:
        """The fit of problems whose closed form is exact (:meth:`ConstantFit.exact`): its
        rows, rank and ``u_ns``, the rows on the row basis the paper's fit would use."""
        B, N, Q = Un.shape
        M_c, basis_c = self._row_basis(X, sub)
        empty = ConstraintModel(
            basis_c, [], torch.zeros(B, 0, dtype=torch.bool, device=Un.device), Q, features
        )
        cmodel = _merge_constant_rows(empty, cf, torch.ones(B, dtype=torch.bool, device=Un.device))
        Uc = cf.basis(X) @ cf.W
        zeros = Un.new_zeros(B)
        info = TrainInfo(
            _closed_form_eq10(cf, Uc, Un, S_max),
            NullSpaceResidual(Un)(Uc, slice(None)).square().sum((-1, -2)),
            M_ns,
            M_c,
            torch.zeros(B, len(cmodel.weights), dtype=torch.long, device=Un.device),
            [],
            torch.full((B,), int(RowModel.CONSTANT), dtype=torch.long, device=Un.device),
            zeros,
            method="joint",
            predictability=cf.rho,
            ambiguous=cf.ambiguous.clone(),
            closed_form=torch.ones(B, dtype=torch.bool, device=Un.device),
            heldout=torch.zeros(B, dtype=torch.bool, device=Un.device),
        )
        return Fit(NullSpaceComponent(cf.basis, cf.W, scale), cmodel, Uc * scale[:, None, None], info)

    def _fit_joint_paper(
        self, stages: _Stages, X, U, Un, scale, sub, S_max: int, features, M_ns: int, recorder: Recorder, cf
    ) -> Fit:
        """:meth:`_fit_joint` where the closed form ``cf`` is not exact: the paper's fit, then
        the closed form or the held-out reading where they explain the data better (``Un``,
        ``scale``: ``U`` normalised; ``sub``: the model-selection points)."""
        B, N, Q = U.shape
        use = cf.explains()
        reference = None
        if self.row_model == "auto" and self.constraint_basis != 1 and bool(use.any()):
            reference = (*self._closed_form_reference(stages, X, Un, sub, S_max), use)
        fit = self._fit(stages, X, U, None, features, None, M_ns, recorder, reference)
        info = fit.info
        info.method = "joint"
        info.predictability = cf.rho
        # the closed form replaces constant rows, and state-dependent ones where it clearly
        # reads fewer task dimensions, but some (the paper's rows then took null motion for a
        # task; a reading of none can be a state-dependent task of small motion)
        n_rows = fit.constraint.active.sum(1)
        fewer = ~cf.ambiguous & (cf.rank >= 1) & (cf.rank < n_rows)
        constant = (info.row_kind == 0).all(1)  # all() of no rows is True
        # constant rows of more task dimensions than the closed form clearly reads: its
        # reading stands even where it does not explain the data (a poor regression only
        # loses null directions, so the extra rows have no support; flagged below)
        todo = use & (constant | fewer) | (constant & fewer)
        info.closed_form = todo
        # the reading matters where the closed form made the fit, or where the paper's rows
        # are constant and some constant reading explains the data (a direction predictable
        # to EXPLAINED_MAX): e.g. a null direction the spectrum cannot tell from a task
        info.ambiguous = cf.ambiguous & (todo | (constant & (cf.rho[:, 0] <= EXPLAINED_MAX)))
        # state-dependent rows by held-out eq. (10) where the paper's rows stand; and where the
        # closed form reads no task (a state-dependent task of small motion reads so) or
        # explains the data only by its clause for null spaces of two or more dimensions (not
        # to EXPLAINED_MAX): there rows that leave much less unpredictable replace it
        loose = todo & ((cf.rank == 0) | (cf.null_rho() > EXPLAINED_MAX))
        held = (~todo | loose) if self._heldout_rows() else torch.zeros_like(todo)
        hf = (
            stages.heldout.fit(
                X,
                Un,
                fit.constraint.basis,
                list(fit.constraint.weights),
                n_rows,
                cf.rows,
                self.groups,
                S_max,
                held,
                loose,
                torch.where(loose, cf.rank, -1),
                sub,
            )
            if bool(held.any())
            else None
        )
        # constant rows of more task dimensions than the closed form reads, where it explains
        # nothing: its reading only loses null directions to a poor regression, so no constant
        # reading supports that rank (a rank the closed form reads stands: Table II's (x, z)
        # keeps constant rows at it); flagged, whether or not a clear reading replaced them
        unsupported = constant & ~use & (n_rows > cf.rank)
        # the paper's constant rows at the rank the closed form clearly reads: two readings
        # agree, so a held-out reading that is not clear (noise limits how far the held-out
        # share can drop) does not make the rank ambiguous
        agree = constant & ~cf.ambiguous & (n_rows == cf.rank)
        if not bool(todo.any()):
            return _flag_unsupported(self._take_heldout(fit, hf, held, X, Un, scale, agree), unsupported)
        cns = NullSpaceComponent(cf.basis, cf.W, scale)
        ns_model = cns if bool(todo.all()) else _where_ns(todo, cns, fit.ns)
        Uc = cf.basis(X) @ cf.W
        Uns = torch.where(todo[:, None, None], Uc, fit.U_ns / scale[:, None, None])
        cmodel = _merge_constant_rows(fit.constraint, cf, todo)
        n_keep = len(cmodel.weights)
        row_kind = torch.zeros(B, n_keep, dtype=info.row_kind.dtype, device=U.device)
        row_kind[:, : info.row_kind.shape[1]] = info.row_kind
        eq10_c = _closed_form_eq10(cf, Uc, Un, info.eq10.shape[1] - 1)
        info.eq10 = torch.where(todo[:, None], eq10_c, info.eq10)
        cost = NullSpaceResidual(Un)(Uc, slice(None)).square().sum((-1, -2))
        info.ns_cost = torch.where(todo, cost, info.ns_cost)
        info.row_kind = row_kind
        fit = Fit(ns_model, cmodel, Uns * scale[:, None, None], info)
        return _flag_unsupported(self._take_heldout(fit, hf, held, X, Un, scale, agree), unsupported)

    def _heldout_rows(self) -> bool:
        """The held-out reading runs (state-dependent rows are allowed)."""
        return self.row_model != "constant" and self.constraint_basis != 1

    def _take_heldout(
        self, fit: Fit, hf: HeldOutFit | None, held: Tensor, X, Un, scale, agree: Tensor
    ) -> Fit:
        """``fit`` with the held-out reading's rows, rank and ``u_ns`` where it is clear
        (:class:`~torch_constraints.learn.heldout.HeldOutRows`); where it is not and the
        paper's rows stand, the rank is ambiguous unless they ``agree`` with the closed
        form's clear reading."""
        info = fit.info
        B, N, Q = Un.shape
        info.heldout = torch.zeros(B, dtype=torch.bool, device=Un.device)
        if hf is None:
            return fit
        info.heldout_share = hf.E
        take = hf.tried & hf.clear & (~info.closed_form | hf.varies)
        info.ambiguous = info.ambiguous | (hf.tried & ~hf.clear & ~info.closed_form & ~agree)
        if not bool(take.any()):
            return fit
        info.heldout = take
        info.closed_form = info.closed_form & ~take
        cmodel = _merge_rows(fit.constraint, hf.weights, hf.rank, take)
        parts = [
            NullSpaceComponent(*hf.ns[b], scale[b : b + 1]) if bool(t) else fit.ns.select(slice(b, b + 1))
            for b, t in enumerate(take.tolist())
        ]
        ns_model = NullSpaceComponent.cat(parts)
        Uh = ns_model.basis(X) @ ns_model.weight.detach()
        Uns = torch.where(take[:, None, None], Uh, fit.U_ns / scale[:, None, None])
        n_keep = len(cmodel.weights)
        row_kind = torch.zeros(B, n_keep, dtype=info.row_kind.dtype, device=Un.device)
        row_kind[:, : info.row_kind.shape[1]] = info.row_kind
        row_kind[take] = 1
        info.row_kind = row_kind
        if info.choice is not None:
            info.choice = torch.where(take, torch.full_like(info.choice, int(RowModel.RBF)), info.choice)
        e10 = _model_eq10(cmodel, X, Uh, Un, info.eq10.shape[1] - 1)
        info.eq10 = torch.where(take[:, None], e10, info.eq10)
        cost = NullSpaceResidual(Un)(Uh, slice(None)).square().sum((-1, -2))
        info.ns_cost = torch.where(take, cost, info.ns_cost)
        return Fit(ns_model, cmodel, Uns * scale[:, None, None], info)

    def _fit_subsets(self, stages: _Stages, X, U, Phi, features, M_ns: int, recorder: Recorder) -> Fit:
        """Algorithm 1 under the joint method: the paper's fit (eq. 12 on step 1's ``u_ns``),
        replaced where the candidate-row subsets read the rank clearly
        (:class:`~torch_constraints.learn.subsets.SubsetRows`: the fewest rows whose ``N_T u``
        is predictable held out) by that selection and ``u_ns = N_T u`` regressed on RBFs.
        Where every problem reads clearly the paper's fit is not run (no step 1)."""
        B, N, Q = U.shape
        R = Phi.shape[-2]
        S_max = self._max_rank(R, Q)
        if n_subsets(R, S_max) > MAX_SUBSETS:  # too many rows to read by subsets: the paper's
            fit = self._fit(stages, X, U, Phi, features, None, M_ns, recorder)
            fit.info.method = "joint"
            fit.info.closed_form = torch.zeros(B, dtype=torch.bool, device=U.device)
            return fit
        Un, scale = normalise(U)
        sf = stages.subsets.fit(X, Un, Phi, self.groups, S_max)
        todo = sf.clear
        if bool(todo.all()):
            fit = self._empty_fit(X, Un, Phi, features, sf, S_max)
        else:
            fit = self._fit(stages, X, U, Phi, features, None, M_ns, recorder)
        info = fit.info
        info.method = "joint"
        info.closed_form = todo
        # where the subsets read nothing clearly, the paper's rows rest on step 1's u_ns, which
        # eq. (6) determines only for a one-dimensional null space: their rank is not decided
        # where they leave more, or keep every candidate row (eq. 12's answer where u_ns misses
        # null motion the candidates span) (design notes, "Algorithm 1 by subsets")
        n_rows = fit.constraint.active.sum(1)
        loose = ~todo & ((Q - n_rows >= 2) | (n_rows == R))
        if bool(loose.any()):
            info.ambiguous = loose if info.ambiguous is None else info.ambiguous | loose
        if not bool(todo.any()):
            return fit
        if info.choice is not None:
            info.choice = torch.where(todo, torch.zeros_like(info.choice), info.choice)  # constant
        cns = NullSpaceComponent(sf.basis, sf.W, scale)
        ns_model = cns if bool(todo.all()) else _where_ns(todo, cns, fit.ns)
        Uc = sf.basis(X) @ sf.W
        Uns = torch.where(todo[:, None, None], Uc, fit.U_ns / scale[:, None, None])
        cmodel = _merge_constant_rows(fit.constraint, sf, todo)
        row_kind = torch.zeros(B, len(cmodel.weights), dtype=info.row_kind.dtype, device=U.device)
        row_kind[:, : info.row_kind.shape[1]] = info.row_kind
        row_kind[todo] = 0
        info.row_kind = row_kind
        info.eq10 = torch.where(
            todo[:, None], _subset_eq10(sf, Phi, Uc, Un, info.eq10.shape[1] - 1), info.eq10
        )
        cost = NullSpaceResidual(Un)(Uc, slice(None)).square().sum((-1, -2))
        info.ns_cost = torch.where(todo, cost, info.ns_cost)
        return Fit(ns_model, cmodel, Uns * scale[:, None, None], info)

    def _row_basis(self, X: Tensor, sub: Tensor | None) -> tuple[int, RBFBasis]:
        """``(M_c, basis)``: the RBFs of the row angles, ``constraint_basis`` of them
        (``"auto"``: 16 for ``P <= 2``, else 20), placed on the model-selection points ``sub``."""
        if self.constraint_basis == "auto":
            M_c = 16 if X.shape[-1] <= 2 else 20
        else:
            M_c = int(self.constraint_basis)
        Xs = X if sub is None else X[:, sub]
        return M_c, RBFBasis.fit(Xs, M_c, self.centres, seed=self.seed, width_scale=self.constraint_width)

    def _empty_fit(self, X, Un, Phi, features, sf: SubsetFit, S_max: int) -> Fit:
        """A fit with no rows (the row basis as the paper's fit makes it), for
        :meth:`_fit_subsets` to fill in: every problem's rows come from the subset reading."""
        B, N, Q = Un.shape
        sub = selection_points(N, self.select_points, self.seed, self.groups, Un.device)
        M_c, basis_c = self._row_basis(X, sub)
        R = Phi.shape[-2]
        cm = ConstraintModel(basis_c, [], torch.zeros(B, 0, dtype=torch.bool, device=Un.device), R, features)
        zeros = Un.new_zeros(B)
        info = TrainInfo(
            Un.new_full((B, S_max + 1), math.nan),
            zeros,
            sf.basis.num_basis,
            M_c,
            torch.zeros(B, 0, dtype=torch.long, device=Un.device),
            [],
            torch.zeros(B, dtype=torch.long, device=Un.device),
            zeros.clone(),
        )
        ns = NullSpaceComponent(sf.basis, sf.W, Un.new_ones(B))
        return Fit(ns, cm, Un.new_zeros(B, N, Q), info)

    def _closed_form_reference(self, stages: _Stages, X, Un, sub, S_max: int) -> tuple[Tensor, Tensor]:
        """The closed form's held-out eq. (10) ``(B,)`` on the row-model selection's split, and
        the rank it reads there."""
        Xs, Us = (X, Un) if sub is None else (X[:, sub], Un[:, sub])
        gs = self.groups if sub is None or self.groups is None else self.groups[sub.cpu()]
        B, n = Us.shape[:2]
        tr, va = split_masks(B, n, self.val_frac, self.seed + 1, Us, gs)
        ti, vi = tr[0].nonzero().squeeze(1), va[0].nonzero().squeeze(1)
        cf = stages.constant.fit(Xs[:, ti], Us[:, ti], None if gs is None else gs[ti.cpu()], S_max)
        return _held_out_eq10(cf, Xs, Us, ti, vi), cf.rank


def _held_out_eq10(cf: ConstantFit, X: Tensor, Un: Tensor, tr: Tensor, va: Tensor) -> Tensor:
    """Eq. (10) ``(B,)`` on the points ``va`` of the closed form ``cf`` with ``u_ns``'s weights
    fitted on the points ``tr`` (index tensors)."""
    Np = cf.projection()
    W = cf.weights(X[:, tr], Un[:, tr] @ Np)
    Uc = cf.basis(X[:, va]) @ W
    return eq10(Uc, Un[:, va] - Uc, Np[:, None])


def _reorder(fit: Fit, order: Tensor) -> Fit:
    """``fit``, whose problem ``i`` is problem ``order[i]`` of the batch, in batch order."""
    inv = torch.argsort(order)
    return Fit(fit.ns.select(inv), fit.constraint.select(inv), fit.U_ns[inv], fit.info.select(inv))


def _flag_unsupported(fit: Fit, unsupported: Tensor) -> Fit:
    """``fit`` with its rank ambiguous where ``unsupported`` and the held-out reading did not
    replace the rows."""
    info = fit.info
    info.ambiguous = info.ambiguous | (unsupported & ~info.heldout)
    return fit


def _flag_disputed(fit: Fit, cf: ConstantFit, S_max: int) -> Fit:
    """``fit`` with its rank ambiguous where its rows are constant (the closed form's kind of
    answer), the held-out reading did not replace them, and the closed form's own spectrum
    disputes its reading (:meth:`~torch_constraints.learn.constant.ConstantFit.disputed`)."""
    info = fit.info
    constant = (info.row_kind == int(RowModel.CONSTANT)).all(1)
    held = torch.zeros_like(constant) if info.heldout is None else info.heldout
    info.ambiguous = info.ambiguous | (cf.disputed(S_max) & constant & ~held)
    return fit


def _shown(mask: Tensor) -> tuple[int, str]:
    idx = mask.nonzero().squeeze(1).tolist()
    return len(idx), ", ".join(map(str, idx[:10])) + (", ..." if len(idx) > 10 else "")


def _flag_ordered(fit: Fit, ordered: Tensor | None) -> Fit:
    """``fit`` with its rank ambiguous where the points are in trajectory order without
    ``groups`` (``ordered (B,)``, :func:`~torch_constraints.learn.splits.ordered_like_trajectories`):
    their held-out readings do not test the method's assumption."""
    if ordered is not None and bool(ordered.any()):
        amb = fit.info.ambiguous
        fit.info.ambiguous = ordered if amb is None else amb | ordered.to(amb.device)
    return fit


def _warn_ambiguous(fit: Fit, ordered: Tensor | None = None) -> Fit:
    """One warning naming the problems whose rank the data do not clearly decide; the
    problems ``ordered`` (:func:`_flag_ordered`) get their own, which asks for ``groups``."""
    amb = fit.info.ambiguous
    if amb is not None and ordered is not None and bool(ordered.any()):
        ordered = ordered.to(amb.device)
        n, shown = _shown(ordered)
        warnings.warn(
            f"the points of {n} of {len(amb)} problem(s) ({shown}) are in trajectory order "
            "(consecutive states far closer than the data's spread) and no groups= were given: "
            "the held-out points of model selection are then neighbours in time of training "
            "points, which predict the task motion as well as the null-space motion, so these "
            "data as given do not decide the rank. Pass groups= (each point's trajectory) with "
            "several trajectories whose task motion differs at the same states (the method's "
            "assumption, §III).",
            AmbiguousRankWarning,
            stacklevel=4,
        )
        amb = amb & ~ordered
    if amb is not None and bool(amb.any()):
        n, shown = _shown(amb)
        warnings.warn(
            f"the data do not clearly decide the rank of {n} of {len(amb)} problem(s) "
            f"({shown}): what the state predicts of the motion has no clear gap by rank "
            "(train_info.predictability, train_info.heldout_share); the rank returned is the "
            "most likely one. More data, "
            "or more varied task targets, would decide it.",
            AmbiguousRankWarning,
            stacklevel=4,
        )
    return fit


def _merge_rows(cm: ConstraintModel, weights: list[Tensor], rank: Tensor, take: Tensor) -> ConstraintModel:
    """``cm`` with the rows ``weights`` (``(B, M, R - 1)`` each on ``cm``'s basis) and ``rank``
    where ``take``."""
    B = take.shape[0]
    n_old = len(cm.weights)
    n = max(n_old, int(torch.where(take, rank, 0).max()))
    t = take[:, None, None]
    out = []
    for s in range(n):
        new = weights[s] if s < len(weights) else torch.zeros_like(weights[0])
        old = cm.weights[s].detach() if s < n_old else torch.zeros_like(new)
        out.append(torch.where(t, new, old).contiguous())
    active = torch.zeros(B, n, dtype=torch.bool, device=take.device)
    active[:, :n_old] = cm.active
    active = torch.where(take[:, None], torch.arange(n, device=take.device)[None] < rank[:, None], active)
    return ConstraintModel(cm.basis, out, active.contiguous(), cm.row_dim, cm.features)


def _model_eq10(cm: ConstraintModel, X: Tensor, Uc: Tensor, Un: Tensor, S_max: int) -> Tensor:
    """Eq. (10) ``(B, S_max + 1)`` of ``u_ns`` ``Uc`` with the first ``0..S_max`` rows of ``cm``
    (normalised units; ``nan`` past a problem's rank)."""
    A = cm.constraint(X)  # (B, N, S, Q), zero past the rank
    eye = torch.eye(Un.shape[-1], dtype=Un.dtype, device=Un.device)
    rank = cm.active.sum(1)
    out = []
    for s in range(S_max + 1):
        As = A[:, :, :s]
        e = eq10(Uc, Un - Uc, eye - As.transpose(-1, -2) @ As)
        out.append(torch.where(s <= rank, e, torch.full_like(e, math.nan)))
    return torch.stack(out, 1)


def _merge_constant_rows(cm: ConstraintModel, cf: ConstantFit, take: Tensor) -> ConstraintModel:
    """``cm`` with the closed form's rows (constant angles over the ``M`` RBFs, which sum to
    one) and rank where ``take``."""
    B, Q, _ = cf.rows.shape
    M = cm.basis.num_basis if cm.basis is not None else 1
    weights = [unit_to_angles(cf.rows[:, s])[:, None, :].expand(B, M, Q - 1) for s in range(Q)]
    return _merge_rows(cm, weights, cf.rank, take)


def _closed_form_eq10(cf: ConstantFit, Uc: Tensor, Un: Tensor, S_max: int) -> Tensor:
    """Eq. (10) ``(B, S_max + 1)`` of the closed form's ``u_ns`` with its first ``0..S_max``
    task rows (normalised units)."""
    eye = torch.eye(Un.shape[-1], dtype=Un.dtype, device=Un.device)
    out = []
    for s in range(S_max + 1):
        rows = cf.rows[:, :s]
        Nm = (eye - rows.transpose(1, 2) @ rows)[:, None]
        out.append(eq10(Uc, Un - Uc, Nm))
    return torch.stack(out, 1)


def _subset_eq10(sf: SubsetFit, Phi: Tensor, Uc: Tensor, Un: Tensor, S_max: int) -> Tensor:
    """Eq. (10) ``(B, S_max + 1)`` of the subset reading's ``u_ns`` with the best subset of
    each size ``0..S_max`` (normalised units)."""
    eye = torch.eye(Un.shape[-1], dtype=Un.dtype, device=Un.device)
    out = []
    for k in range(S_max + 1):
        if k >= sf.best.shape[1]:
            out.append(torch.full_like(Un[:, 0, 0], math.nan))
            continue
        A = sf.best[:, k, None, :, None].to(Phi.dtype) * Phi  # the subset's rows, others 0
        out.append(eq10(Uc, Un - Uc, eye - torch.linalg.pinv(A) @ A))
    return torch.stack(out, 1)


def _where_ns(take: Tensor, a: NullSpaceComponent, b: NullSpaceComponent) -> NullSpaceComponent:
    """Per problem ``a`` where ``take`` else ``b`` (bases padded to one size)."""
    M = max(a.basis.num_basis, b.basis.num_basis)
    ba, bb = a.basis.padded(M), b.basis.padded(M)
    pad = lambda w: torch.cat([w, w.new_zeros(w.shape[0], M - w.shape[1], w.shape[2])], 1)  # noqa: E731
    t = take[:, None, None]
    basis = RBFBasis(
        torch.where(t, ba.centres, bb.centres),
        torch.where(take, ba.width, bb.width),
        torch.where(take[:, None], ba.scale, bb.scale),
    )
    weight = torch.where(t, pad(a.weight.detach()), pad(b.weight.detach()))
    return NullSpaceComponent(basis, weight, a.scale)
