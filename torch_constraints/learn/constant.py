"""Constant constraints in closed form: ``u_ns``, the rows and the rank jointly (eq. 10, §III-C).

For a constant projector ``N`` of rank ``Q - S`` and ``u_ns = W^T beta``, eq. (10) minimised
over ``W`` is ``tr(N U^T (I - H) U N)`` (``H`` the hat matrix of ``beta``): ``u_ns`` is the
least-squares fit of ``N u``, and the null space is where ``u`` is predictable from the state.
Which directions those are, and how many, is read off the held-out residuals ``R`` of the
regression of ``u`` on ``beta``: along a direction ``v`` of the null space ``v.u`` is a function
of the state and ``v.R`` is small; along a task direction ``v.u = v.A^+ b`` varies between
observations at the same state and ``v.R`` is about as large as ``v.u`` itself. The
*predictability spectrum* ``rho`` (generalised eigenvalues of ``sum R R^T`` against
``sum u u^T``) is that ratio per direction; a direction is in the task space when more than
the motion along it is markedly less predictable than along the null directions
(:func:`null_dimension`). No step-1 estimate enters, so
the answer does not depend on which of eq. (6)'s exact solutions a solver finds (for null
spaces of dimension >= 2 there are many), and the test is per direction, so a task motion ten
times smaller than the null-space motion counts as much as a large one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import torch
from torch import Tensor

from .._cancel import checkpoint
from .._progress import bar
from ..basis import RBFBasis
from .predict import GRID_SIZES, KMEANS_SIZES, candidate_groups, loo_residuals, pick_bases
from .refine import REFINE_WIDTHS, ridge_weights

__all__ = ["ConstantFit", "ConstantRows", "predictability_spectrum", "null_dimension", "EXPLAINED_MAX"]

#: the bounds of the split between null and task directions (:func:`null_dimension`): a task
#: direction has at least ``TASK_MIN`` of its motion unpredictable, a null direction at most
#: ``NULL_MAX``; ``RHO_FLOOR``: shares below it are equally predictable (1 % r.m.s.)
TASK_MIN, NULL_MAX, RHO_FLOOR = 0.05, 0.5, 1e-3
#: relative ridges (:func:`~torch_constraints.learn.predict.ridge_design`) of the candidate
#: regressions held out by group: each candidate basis is read with each. A held-out roll-out
#: can lie where no other passes, and there an unregularised fit extrapolates wildly; without
#: groups least squares only (design notes, "Ridge candidates for held-out roll-outs")
RIDGES = (0.0, 1e-8)
#: a ridge regression's reading counts only where its first task direction is wholly
#: unpredictable (rho >= this): shrinkage lowers every direction's held-out residual, so a
#: task whose motion the state partly predicts could otherwise pass for a null direction
RIDGE_TASK_MIN = 1.0
#: a constant constraint explains the data when its null directions are predictable to this
#: (:meth:`ConstantFit.explains`; design notes, "Null spaces of any dimension")
EXPLAINED_MAX = 5e-4


def null_dimension(rho: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """The null-space dimension ``k (B,)`` read off a predictability spectrum ``rho (B, Q)``
    (ascending) and whether the reading is ambiguous ``(B,)``.

    Returns ``k``, the log-ratio of its gap ``(B,)`` and the ambiguity. The split goes into
    the largest gap (ratio) between consecutive ``rho``: below it the
    directions whose motion the state predicts, above it those it does not. A split is
    admissible when the last null direction has ``rho <= NULL_MAX`` and the first task
    direction ``rho >= TASK_MIN``; all-task (``k = 0``) scores ``rho_1 / TASK_MIN``, all-null
    (``k = Q``) ``NULL_MAX / rho_Q``. A ratio, not a threshold, so that a null direction that
    noise or approximation error makes a little unpredictable does not count as a task, and a
    task whose motion is half predictable (a fixed target) still does. Ambiguous: the best gap
    is under 4x, or another admissible split is nearly as good (within a factor 2 in log).
    """
    B, Q = rho.shape
    r, gaps = _split_gaps(rho)
    ok = torch.ones_like(gaps, dtype=torch.bool)
    ok[:, 1:] &= r <= math.log(NULL_MAX)  # the last null direction is mostly predictable
    ok[:, :Q] &= r >= math.log(TASK_MIN)  # the first task direction is unpredictable enough
    score = torch.where(ok, gaps, -math.inf)
    top = score.topk(min(2, Q + 1), dim=1)
    k = top.indices[:, 0]
    best = top.values[:, 0]
    second = top.values[:, 1] if Q >= 1 else torch.full_like(best, -math.inf)
    ambiguous = (best < math.log(4)) | (second > 0.5 * best)
    return k, best, ambiguous


def _split_gaps(rho: Tensor) -> tuple[Tensor, Tensor]:
    """``log rho`` (floored at ``RHO_FLOOR``, ``nan`` as ``inf``) ``(B, Q)`` and the log-ratio
    gap of each split ``k = 0..Q`` ``(B, Q + 1)``: ``rho_{k+1} / rho_k``, with ``rho_0 =
    TASK_MIN`` and ``rho_{Q+1} = NULL_MAX``."""
    r = torch.nan_to_num(rho, nan=math.inf).clamp_min(RHO_FLOOR).log()
    lo = torch.cat([torch.full_like(r[:, :1], math.log(TASK_MIN)), r], 1)  # rho_k, k = 0..Q
    hi = torch.cat([r, torch.full_like(r[:, :1], math.log(NULL_MAX))], 1)  # rho_{k+1}
    return r, hi - lo


def predictability_spectrum(R: Tensor, U: Tensor, weight: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """``rho (B, Q)`` ascending and the directions ``V (B, Q, Q)`` (columns) of the generalised
    eigenproblem ``C v = rho G v``, ``C = sum w R R^T``, ``G = sum w u u^T`` (points weighted by
    ``weight (B, N)``): ``rho`` is the held-out share of the motion along ``v``."""
    w = torch.ones_like(U[..., 0]) if weight is None else weight
    C = (R * w[..., None]).transpose(1, 2) @ R
    G = (U * w[..., None]).transpose(1, 2) @ U
    return _pencil(C, G)


def _pencil(C: Tensor, G: Tensor) -> tuple[Tensor, Tensor]:
    """:func:`predictability_spectrum` of the sums ``C``, ``G`` ``(B, Q, Q)``."""
    eye = torch.eye(G.shape[-1], dtype=G.dtype, device=G.device)
    fi = torch.finfo(G.dtype)
    rel = max(1e-12, 100 * fi.eps)  # a singular G (u in fewer than Q directions): float32 too
    G = G + (rel * G.diagonal(dim1=-2, dim2=-1).sum(-1) + fi.tiny)[:, None, None] * eye
    L = torch.linalg.cholesky(G)
    Li = torch.linalg.solve_triangular(L, eye.expand_as(G), upper=False)
    rho, Y = torch.linalg.eigh(Li @ C @ Li.transpose(1, 2))
    return rho, Li.transpose(1, 2) @ Y


@dataclass(frozen=True)
class ConstantFit:
    """The closed-form constant constraint of ``B`` problems.

    Attributes:
        rank: ``(B,)``.
        rows: ``(B, Q, Q)`` orthonormal rows, the ``rank`` task rows first (most unpredictable
            first), then the null space's.
        basis, W: the ``u_ns`` model ``W^T beta`` (normalised units), ``W (B, M, Q)``.
        rho: ``(B, Q)`` the predictability spectrum at the chosen basis (ascending).
        ambiguous: ``(B,)`` the spectrum's split is not clear (:func:`null_dimension`).
        ridge: ``(B,)`` the relative ridge of the ``u_ns`` regression (0: least squares).
    """

    rank: Tensor
    rows: Tensor
    basis: RBFBasis
    W: Tensor
    rho: Tensor
    ambiguous: Tensor
    ridge: Tensor

    def weights(self, X: Tensor, Y: Tensor) -> Tensor:
        """The ``u_ns`` weights ``(B, M, Q)`` of the regression of ``Y`` on the basis at ``X``
        (with the model's ridge)."""
        return ridge_weights(self.basis(X), Y, self.ridge)

    def explains(self) -> Tensor:
        """``(B,)``: the constant constraint explains the data. Either the state predicts
        every one of its null directions to within ``EXPLAINED_MAX`` (2 % r.m.s.), or it clearly
        reads a null space of two or more dimensions whose directions are all below
        ``TASK_MIN`` (there eq. 6 does not determine ``u_ns``, so step 1's estimate is no
        better). False where it reads no null direction (that reading says nothing a fit of
        state-dependent rows could not). A state-dependent constraint has no fixed direction
        free of task motion everywhere: its best constant reading leaves more of the motion
        unpredictable."""
        k = self.rho.shape[-1] - self.rank
        rho = self.null_rho()
        return (k >= 1) & ((rho <= EXPLAINED_MAX) | ((k >= 2) & ~self.ambiguous & (rho <= TASK_MIN)))

    def exact(self) -> Tensor:
        """``(B,)``: a clear reading of one or more task rows whose null directions the state
        predicts to within ``EXPLAINED_MAX``. There the closed form is the fit, and the paper's
        steps are not run (they only decided whether state-dependent rows were wanted, and on
        every such problem measured they were not; design notes, "Exact closed forms skip
        the paper's steps")."""
        return self.explains() & ~self.ambiguous & (self.rank >= 1) & (self.null_rho() <= EXPLAINED_MAX)

    def disputed(self, S_max: int | None = None) -> Tensor:
        """``(B,)``: the model's own spectrum has a clearly larger gap (twice the reading's,
        in log, the factor of :func:`null_dimension`'s ambiguity) at a split with one or more
        null directions, admissible or not. The reading comes from the clearest candidate and
        from the bounds ``TASK_MIN``/``NULL_MAX``; where the model's spectrum disputes it, a
        direction lies between a poorly predicted null direction and a task, and the data do
        not say which (short trajectories of a nonlinear ``u_ns``: design notes, "Null spaces
        of any dimension"). A flag only: it changes no fit. ``S_max``: a largest gap at more
        task rows than that (a rank the caller capped) does not dispute."""
        gaps = torch.nan_to_num(_split_gaps(self.rho)[1], nan=-math.inf)  # inf - inf: no gap
        Q = self.rho.shape[-1]
        k = Q - self.rank
        lo = 1 if S_max is None else max(1, Q - S_max)
        best, j = gaps.max(1)
        at_k = gaps.gather(1, k[:, None])[:, 0]
        return (j != k) & (j >= lo) & (best >= 2 * at_k)

    def select(self, idx: Tensor) -> ConstantFit:
        """The problems ``idx`` of the batch."""
        return ConstantFit(
            self.rank[idx],
            self.rows[idx],
            self.basis.select(idx),
            self.W[idx],
            self.rho[idx],
            self.ambiguous[idx],
            self.ridge[idx],
        )

    def null_rho(self) -> Tensor:
        """``(B,)`` the largest ``rho`` of the null directions (``-inf`` where there are none)."""
        Q = self.rho.shape[-1]
        null = torch.arange(Q, device=self.rho.device)[None] < (Q - self.rank)[:, None]
        return torch.where(null, torch.nan_to_num(self.rho, nan=math.inf), -math.inf).amax(-1)

    def projection(self) -> Tensor:
        """``N (B, Q, Q)`` of the chosen rank."""
        B, Q, _ = self.rows.shape
        null = torch.arange(Q, device=self.rank.device)[None] >= self.rank[:, None]  # (B, Q)
        Vn = self.rows * null[..., None].to(self.rows.dtype)
        return Vn.transpose(1, 2) @ Vn


@dataclass(frozen=True)
class ConstantRows:
    """The constant row model of Algorithm 2 in closed form, joint with ``u_ns``.

    Candidate bases: the sizes of :data:`~torch_constraints.learn.predict.GRID_SIZES` (grid and
    cell placements, ``P <= 2``) or :data:`~torch_constraints.learn.predict.KMEANS_SIZES` up to a
    third of the points, times :data:`~torch_constraints.learn.refine.REFINE_WIDTHS`; with
    ``groups`` each also as the ridge regressions of ``ridges``. The null space has the largest
    dimension read off some candidate's predictability spectrum (:func:`null_dimension`); of
    the candidates that read it clearly (all, if none does), the one with the lowest held-out
    eq. (10) at that rank makes the model.
    """

    centres: str = "auto"
    seed: int = 0
    ridges: tuple[float, ...] = RIDGES

    def fit(
        self,
        X: Tensor,
        Un: Tensor,
        groups: Tensor | None,
        S_max: int,
        min_rank: int = 0,
        sub: Tensor | None = None,
        progress: bool = False,
    ) -> ConstantFit:
        """Fit ``X (B, N, P)``, normalised ``Un (B, N, Q)`` (``groups``: the points' labels, held
        out together), rank between ``min_rank`` and ``S_max``. With ``sub`` the rank, rows and
        basis are chosen on those points, and ``u_ns``'s weights fitted on all."""
        if sub is not None:
            fit = self.fit(
                X[:, sub],
                Un[:, sub],
                None if groups is None else groups[sub.cpu()],
                S_max,
                min_rank,
                progress=progress,
            )
            return replace(fit, W=fit.weights(X, Un @ fit.projection()))
        B, N, Q = Un.shape
        P = X.shape[-1]
        sizes = tuple(m for m in (GRID_SIZES if P <= 2 else KMEANS_SIZES) if m <= max(1, N // 3))
        sizes = sizes or (max(1, min(N // 3, 16)),)
        cands, lams, Cs, ks, gaps, ambs = [], [], [], [], [], []
        G = Un.transpose(1, 2) @ Un
        # the widths of a placement as one batch of W * B problems: the same values as one
        # width at a time, in a tenth of the calls
        groups_iter = candidate_groups(X, sizes, self.centres, self.seed, REFINE_WIDTHS)
        for group, betas in (
            bar(groups_iter, desc="closed form (candidate bases)") if progress else groups_iter
        ):
            W = len(group)
            beta_w, U_w, G_w = betas.flatten(0, 1), Un.repeat(W, 1, 1), G.repeat(W, 1, 1)
            for lam in self.ridges if groups is not None else (0.0,):
                checkpoint()  # a split batch's worker stops here when interrupted
                R = loo_residuals(beta_w, U_w, groups, lam)
                C = R.transpose(1, 2) @ R
                rho_c = _pencil(C, G_w)[0]
                k_c, gap_c, amb_c = null_dimension(rho_c)
                if lam > 0:
                    first = rho_c.gather(1, k_c.clamp(max=Q - 1)[:, None])[:, 0]
                    k_c = torch.where((k_c < Q) & (first >= RIDGE_TASK_MIN), k_c, -1)
                cands.extend(group)
                lams.extend([lam] * W)
                Cs.extend(C.unflatten(0, (W, B)).unbind(0))
                ks.extend(k_c.view(W, B).unbind(0))
                gaps.extend(gap_c.view(W, B).unbind(0))
                ambs.extend(amb_c.view(W, B).unbind(0))
        # the null space: the most directions that some regression clearly predicts (held out,
        # a task direction is hardly predictable, so a poor regression can only lose null
        # directions; an ambiguous reading counts only where no reading is clear, since a
        # task half-predictable by a coarse basis can pass a blurred gap); the clearest such
        # reading says whether it is ambiguous
        k_all, amb_all = torch.stack(ks), torch.stack(ambs)  # (K, B)
        some_clear = (~amb_all).any(0)
        counts = ~amb_all | ~some_clear
        k = torch.where(counts, k_all, -1).amax(0)
        gap = torch.where(counts & (k_all == k), torch.stack(gaps), -math.inf)
        ambiguous = amb_all.gather(0, gap.argmax(0)[None])[0]
        k = k.clamp(min=Q - S_max, max=Q - min_rank)
        # the model's basis at that rank: the lowest held-out eq. (10), the k smallest eigenvalues
        # among the candidates whose own reading is that rank, clearly (if any): one that reads
        # fewer null directions has no better rows for them
        low = torch.arange(Q, device=Un.device)[None] < k[:, None]  # (B, Q)
        scores = torch.nan_to_num((torch.linalg.eigvalsh(torch.stack(Cs)) * low).sum(-1), nan=math.inf)
        agree = (k_all == k) & ~amb_all  # (K, B)
        scores = torch.where(agree | ~agree.any(0), scores, math.inf)
        pick = scores.argmin(0)
        basis = pick_bases(cands, pick)
        beta = basis(X)
        # the picked candidate's own residuals: a padded basis (zero columns where a problem
        # picked a smaller one) would change them, and so make a problem depend on its batch
        C = torch.stack(Cs)[pick, torch.arange(B, device=Un.device)]
        rho, V = _pencil(C, G)
        ambiguous = ambiguous | null_dimension(rho)[2]  # the model's own spectrum as well
        rows = _rows(V, k)
        null = torch.arange(Q, device=Un.device)[None] >= (Q - k)[:, None]
        Vn = rows * null[..., None].to(Un.dtype)
        Nproj = Vn.transpose(1, 2) @ Vn
        ridge = torch.tensor(lams, dtype=Un.dtype, device=Un.device)[pick]
        W = ridge_weights(beta, Un @ Nproj, ridge)
        return ConstantFit(Q - k, rows, basis, W, rho, ambiguous, ridge)


def _rows(V: Tensor, k: Tensor) -> Tensor:
    """Orthonormal rows ``(B, Q, Q)``: the complement of the ``k`` most predictable directions
    (the task rows, most unpredictable first), then an orthonormal basis of those directions.
    ``V`` holds the generalised eigenvectors, ascending ``rho``."""
    B, Q, _ = V.shape
    flip = torch.flip(V, [-1])  # descending rho: task directions first
    # null space: span of the k most predictable (the last k columns of flip)
    null = torch.linalg.qr(V)[0]  # first k columns span the k smallest-rho directions
    rows = torch.empty_like(V)
    for kk in k.unique().tolist():
        m = k == kk
        Vn = null[m][:, :, :kk]  # (b, Q, kk)
        Pn = Vn @ Vn.transpose(1, 2)
        T = flip[m][:, :, : Q - kk]  # task directions, projected out of the null space
        T = T - Pn @ T
        Tq = torch.linalg.qr(T)[0] if Q - kk else T
        rows[m] = torch.cat([Tq, Vn], -1).transpose(1, 2)
    return rows
