"""``refine="eq10"``: a constant constraint and ``u_ns`` refitted jointly by eq. (10), in closed
form, after the rank is chosen (§III-B's combined objective over both unknowns)."""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

import torch
from torch import Tensor

from ..basis import RBFBasis
from ..models import ConstraintModel, NullSpaceComponent
from ..spherical import unit_to_angles
from .predict import candidate_bases, loo_residuals, pick_bases, ridge_design

__all__ = ["JointRefit", "REFINE_WIDTHS"]

#: RBF width factors (times the mean distance between centres) the refit chooses among by
#: leave-one-out eq. (10), for both grid placements where there is a grid. Wide widths make
#: the normalised basis near-polynomial, which smooth policies want; rougher ones want narrow
#: widths (design notes, "Joint refit (refine='eq10')").
REFINE_WIDTHS = (0.3, 0.35, 0.4, 0.45, 0.5, 0.6, 0.7, 1.0, 1.4, 2.0, 2.8, 4.0, 5.6, 8.0)


def lstsq_weights(hat: tuple[Tensor, Tensor, Tensor], Y: Tensor) -> Tensor:
    """Least-squares weights ``W (B, M, Q)`` of ``Y (B, N, Q)`` on the basis whose
    :func:`hat_basis` is ``hat``: ``W = V S^-1 Ub^T Y``."""
    Ub, S, Vh = hat
    return Vh.transpose(1, 2) @ ((Ub.transpose(1, 2) @ Y) / S[..., None])


def ridge_weights(beta: Tensor, Y: Tensor, ridge: Tensor) -> Tensor:
    """Weights ``W (B, M, Q)`` of ``Y (B, N, Q)`` on ``beta``: least squares
    (:func:`lstsq_weights`) where ``ridge (B,)`` is 0, else the ridge regression of
    :func:`~torch_constraints.learn.predict.ridge_design`. Problems of one ridge are solved
    together, so a problem's weights do not depend on its batch."""
    if not bool((ridge != 0).any()):
        return lstsq_weights(hat_basis(beta), Y)
    W = beta.new_empty(beta.shape[0], beta.shape[-1], Y.shape[-1])
    M = beta.shape[-1]
    for lam in ridge.unique().tolist():
        m = ridge == lam
        if lam == 0:
            W[m] = lstsq_weights(hat_basis(beta[m]), Y[m])
        else:
            Yp = torch.cat([Y[m], Y.new_zeros(int(m.sum()), M, Y.shape[-1])], 1)
            W[m] = lstsq_weights(hat_basis(ridge_design(beta[m], lam)), Yp)
    return W


def hat_basis(beta: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Orthonormal columns ``Ub (B, N, M)`` of ``beta`` (directions below ``1e-10`` of the
    largest singular value, ``1.2e-5`` in float32, dropped as zero columns) and the SVD
    factors ``S, Vh`` for the least-squares weights. The SVD is that of ``R`` in
    ``beta = Q R`` (Householder: as accurate as an SVD of ``beta``, and faster for these
    tall matrices)."""
    Qf, Rf = torch.linalg.qr(beta)
    Ur, S, Vh = torch.linalg.svd(Rf)
    keep = S > max(1e-10, 100 * torch.finfo(beta.dtype).eps) * S[:, :1]
    return (Qf @ Ur) * keep[:, None, :].to(beta.dtype), torch.where(keep, S, torch.inf), Vh


@dataclass(frozen=True)
class JointRefit:
    """Eq. (10) minimised jointly over ``u_ns`` and a constant ``A`` (options: ``centres`` and
    ``seed`` as step 1's)."""

    centres: str = "auto"
    seed: int = 0

    def candidates(self, X: Tensor, M: int) -> Iterator[tuple[RBFBasis, Tensor]]:
        """The bases the refit chooses among, with their features at ``X``:
        :data:`REFINE_WIDTHS` times the mean distance between centres, for the grid and the
        cell-midpoint grid when ``M`` RBFs can form one (``P <= 2``, ``M = k**P``), else for
        step 1's placement. Yields ``(basis, beta)``."""
        yield from candidate_bases(X, (M,), self.centres, self.seed, REFINE_WIDTHS)

    def refit(
        self,
        X: Tensor,
        Un: Tensor,
        Uns: Tensor,
        ns_model: NullSpaceComponent,
        cmodel: ConstraintModel,
        row_kind: Tensor,
        sub: Tensor | None,
        groups: Tensor | None,
    ) -> tuple[NullSpaceComponent, ConstraintModel, Tensor, Tensor]:
        """The refitted models, ``u_ns`` at the points (normalised units) and which problems
        were refitted ``(B,)``; the given modules are not changed.

        For a constant projector ``N`` (rank ``Q - S``) and ``u_ns = W^T beta``, eq. (10) is
        ``sum_n ||N u_n - u_ns,n||^2`` (``N`` is an orthogonal projector and ``A`` its
        complement), whose minimum over ``W`` is the least-squares fit of ``N u``; what is left,
        ``tr(N U^T (I - H) U N)`` (``H`` the hat matrix of ``beta``), is smallest for ``N``
        spanned by the ``Q - S`` eigenvectors of ``C = U^T (I - H) U`` with the smallest
        eigenvalues — the rows of ``A`` are the other ``S``. The rank stays the one eq. (10)
        chose in step 3 (the joint minimum falls with every row). Problems whose kept rows are
        all constant (rank between 1 and ``Q - 1``) are refitted. Per problem, the RBF width
        and placement (:meth:`candidates`) are the ones whose *leave-one-out* residuals give the
        lowest sum of those ``Q - S`` eigenvalues (held-out eq. 10; whole ``groups`` left out
        when given; on the model-selection points ``sub`` when given). Why: with ``u_ns`` from
        eq. (6), the row follows eq. (6)'s weakly determined rotation of the whole ``u_ns``
        field (design notes, "Joint refit (refine='eq10')").
        """
        B, N, Q = Un.shape
        rank = cmodel.active.sum(1)
        todo = (row_kind == 0).all(1) & (rank >= 1) & (rank < Q)  # all() of no rows is True
        if not bool(todo.any()):
            return ns_model, cmodel, Uns, todo
        M = ns_model.basis.num_basis
        Xs, Us = (X, Un) if sub is None else (X[:, sub], Un[:, sub])
        groups = groups if sub is None or groups is None else groups[sub.cpu()]
        k = (Q - rank)[:, None]  # null-space dimension per problem
        low = torch.arange(Q, device=Un.device)[None] < k  # the k smallest eigenvalues
        cands, scores = [], []
        for cand, beta_s in self.candidates(Xs, M):
            R = loo_residuals(beta_s, Us, groups)
            ev = torch.linalg.eigvalsh(R.transpose(1, 2) @ R)
            cands.append(cand)
            scores.append(torch.nan_to_num((ev * low).sum(-1), nan=math.inf))
        pick = torch.stack(scores).argmin(0)  # per problem; ties: the first candidate
        best_basis = pick_bases(cands, pick)
        # The chosen basis (placed on the selection points, as step 1's) fitted on all points.
        beta = best_basis(X)
        hat = hat_basis(beta)
        Ub = hat[0]
        R = Un - Ub @ (Ub.transpose(1, 2) @ Un)
        C = R.transpose(1, 2) @ R
        vecs = torch.linalg.eigh(C)[1]  # ascending eigenvalues
        Vn = vecs * low[:, None, :].to(Un.dtype)
        Nproj = Vn @ Vn.transpose(1, 2)  # (B, Q, Q)
        # u_ns: the least-squares fit of N u on beta, W = V S^-1 Ub^T (U N).
        W = lstsq_weights(hat, Un @ Nproj)
        t = todo[:, None, None]
        old = ns_model.basis
        basis = RBFBasis(
            torch.where(t, best_basis.centres, old.centres),
            torch.where(todo, best_basis.width, old.width),
            torch.where(todo[:, None], best_basis.scale, old.scale),
        )
        new_ns = NullSpaceComponent(basis, torch.where(t, W, ns_model.weight.detach()), ns_model.scale)
        # rows: the eigenvectors of the S largest eigenvalues, largest first (constant angles:
        # the normalised basis sums to one)
        rows = []
        for s, Ws in enumerate(cmodel.weights):
            theta = unit_to_angles(vecs[:, :, Q - 1 - s])[:, None, :].expand_as(Ws)
            rows.append(torch.where(t & (rank > s)[:, None, None], theta, Ws.detach()))
        new_cm = ConstraintModel(cmodel.basis, rows, cmodel.active, cmodel.row_dim, cmodel.features)
        return new_ns, new_cm, torch.where(t, beta @ W, Uns), todo
