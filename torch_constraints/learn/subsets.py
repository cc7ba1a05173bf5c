"""Algorithm 1 under the joint method: the rank and the rows read off subsets of the candidate
rows, with no step-1 estimate.

With candidate rows ``Phi(x) (R, Q)`` (a Jacobian) and a selection ``Lambda`` of ``S`` of them,
``A = Lambda Phi`` and eq. (3) gives the null-space component exactly: ``N_A u = N_A A^+ b +
N_A N_A pi = N_A pi``. For a subset ``T`` of the rows, ``N_T(x) u`` is a function of the state
wherever ``T`` holds every task row (then it is ``N_T pi``), and it keeps task motion where
``T`` misses one; task motion differs from trajectory to trajectory (their targets), so it is
not predictable held out. :class:`SubsetRows` measures, for every subset, the held-out
(leave-one-group-out, or leave-one-out) residual share of the regression of ``N_T u`` on RBFs
of the state, the best over the candidate bases of
:func:`~torch_constraints.learn.predict.candidate_bases`; ``E_k`` is the least share over the
subsets of ``k`` rows. The rank is the fewest rows whose share drops clearly: the first ``k``
with ``E_k <= DROP * E_{k-1}`` and ``E_k <= DROP * E_0`` (``0`` where ``u`` itself is
predictable, ``E_0 <= EXPLAINED_MAX``). A reading without such a drop is not clear, and the
trainer then keeps the paper's fit (eq. 12 on step 1's ``u_ns``), which eq. (6) determines only
for a one-dimensional null space: the reason for this reading (design notes, "Algorithm 1 by
subsets").
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import torch
from torch import Tensor

from .._cancel import checkpoint
from ..basis import RBFBasis
from .constant import EXPLAINED_MAX, TASK_MIN
from .predict import GRID_SIZES, KMEANS_SIZES, candidate_bases, loo_residuals, pick_bases
from .refine import REFINE_WIDTHS, hat_basis, lstsq_weights

__all__ = ["DROP", "MAX_SUBSETS", "SubsetFit", "SubsetRows", "n_subsets", "read_shares"]

#: a clear reading: the held-out residual share falls at least this much with the task row
DROP = 1e-2
#: candidate rows are read by subsets up to this many subsets (``R <= 8``); beyond, no reading
MAX_SUBSETS = 256


@dataclass(frozen=True)
class SubsetFit:
    """The subset reading of ``B`` problems.

    Attributes:
        rank: ``(B,)`` rows read.
        rows: ``(B, R, R)`` unit rows in the candidate space (selections), the ``rank`` chosen
            ones first.
        clear: ``(B,)`` the reading is clear (a drop by :data:`DROP`); elsewhere it is not used.
        share: ``(B, K + 1)`` ``E_k``: the least held-out residual share of ``N_T u`` over the
            subsets ``T`` of ``k = 0..K`` rows.
        basis: the RBFs of ``u_ns`` (the best candidate of each problem, one padded basis).
        W: ``(B, M, Q)`` ``u_ns = basis(X) @ W`` of the chosen subset (normalised units).
        best: ``(B, K + 1, R)`` the best subset of each size, as a mask over the rows.
    """

    rank: Tensor
    rows: Tensor
    clear: Tensor
    share: Tensor
    basis: RBFBasis
    W: Tensor
    best: Tensor


def n_subsets(R: int, S_max: int) -> int:
    """Subsets of at most ``S_max`` of ``R`` rows (the empty one included)."""
    return sum(math.comb(R, k) for k in range(S_max + 1))


def _projections(Phi: Tensor, subsets: list[tuple[int, ...]]) -> list[Tensor]:
    """``N_T(x) = I - Phi_T^+ Phi_T`` ``(B, N, Q, Q)`` of every subset ``T``."""
    Q = Phi.shape[-1]
    eye = torch.eye(Q, dtype=Phi.dtype, device=Phi.device)
    out = []
    for T in subsets:
        if not T:
            out.append(eye.expand(*Phi.shape[:2], Q, Q))
            continue
        A = Phi[:, :, list(T)]
        out.append(eye - torch.linalg.pinv(A) @ A)
    return out


@dataclass(frozen=True)
class SubsetRows:
    """Reads Algorithm 1's rank and rows off the candidate-row subsets (module docstring)."""

    centres: str = "auto"
    seed: int = 0

    def fit(self, X: Tensor, Un: Tensor, Phi: Tensor, groups: Tensor | None, S_max: int) -> SubsetFit:
        """The reading of ``X (B, N, P)``, ``Un (B, N, Q)`` (normalised units) with candidate
        rows ``Phi (B, N, R, Q)``, for ranks ``0..S_max`` (``S_max <= R``)."""
        B, N, Q = Un.shape
        R = Phi.shape[-2]
        subsets = [T for k in range(S_max + 1) for T in itertools.combinations(range(R), k)]
        if n_subsets(R, S_max) > MAX_SUBSETS:
            raise ValueError(f"{R} candidate rows: more than {MAX_SUBSETS} subsets to read")
        Ns = _projections(Phi, subsets)
        V = torch.cat([(Nm @ Un[..., None]).squeeze(-1) for Nm in Ns], -1)  # (B, N, Q * n)
        total = Un.square().sum((1, 2)).clamp_min(torch.finfo(Un.dtype).tiny)
        P = X.shape[-1]
        sizes = tuple(m for m in (GRID_SIZES if P <= 2 else KMEANS_SIZES) if m <= max(1, N // 3))
        sizes = sizes or (max(1, min(N // 3, 16)),)
        cands, shares = [], []
        for cand, beta in candidate_bases(X, sizes, self.centres, self.seed, REFINE_WIDTHS):
            checkpoint()
            res = loo_residuals(beta, V, groups).square().sum(1).view(B, len(subsets), Q).sum(-1)
            cands.append(cand)
            shares.append(res / total[:, None])
        share_all = torch.stack(shares)  # (C, B, n)
        share_T, pick_T = share_all.min(0)  # (B, n): best candidate basis per subset
        size = torch.tensor([len(T) for T in subsets], device=Un.device)
        E, best_idx = [], []
        for k in range(S_max + 1):
            cols = (size == k).nonzero().squeeze(1)
            v, i = share_T[:, cols].min(1)
            E.append(v)
            best_idx.append(cols[i])
        E = torch.stack(E, 1)  # (B, S_max + 1)
        best_idx = torch.stack(best_idx, 1)
        rank, clear = read_shares(E, R, Q)
        chosen = best_idx.gather(1, rank[:, None]).squeeze(1)  # (B,) subset index
        basis = pick_bases(cands, pick_T.gather(1, chosen[:, None]).squeeze(1))
        Vc = V.view(B, N, len(subsets), Q)[torch.arange(B, device=Un.device), :, chosen]
        W = lstsq_weights(hat_basis(basis(X)), Vc)
        members = torch.zeros(len(subsets), R, dtype=torch.bool, device=Un.device)
        for t, T in enumerate(subsets):
            members[t, list(T)] = True
        mask = members[best_idx]  # (B, S_max + 1, R)
        rows = _selection_rows(mask[torch.arange(B, device=Un.device), rank], Un.dtype)
        return SubsetFit(rank, rows, clear, E, basis, W, mask)


def read_shares(E: Tensor, R: int, Q: int) -> tuple[Tensor, Tensor]:
    """``(rank, clear)`` from the shares ``E (B, K + 1)``: rank 0 where ``E_0 <=
    EXPLAINED_MAX``, else the first ``k`` whose share drops by :data:`DROP` (from ``E_{k-1}``
    and from ``E_0``). All ``R`` rows (a share of exactly 0 when they span ``Q``) count only
    where ``E_{R-1}`` is at least :data:`~torch_constraints.learn.constant.TASK_MIN`."""
    B, K1 = E.shape
    rank = torch.zeros(B, dtype=torch.long, device=E.device)
    clear = E[:, 0] <= EXPLAINED_MAX
    found = clear.clone()
    for k in range(1, K1):
        drop = (E[:, k] <= DROP * E[:, k - 1]) & (E[:, k] <= DROP * E[:, 0])
        if k == R:
            drop = drop & (E[:, k - 1] >= TASK_MIN)
        new = ~found & drop
        rank = torch.where(new, k, rank)
        found = found | drop
        clear = clear | new
    return rank, clear


def _selection_rows(mask: Tensor, dtype: torch.dtype) -> Tensor:
    """Unit rows ``(B, R, R)``: the selected candidate rows first (in order), then the others."""
    B, R = mask.shape
    eye = torch.eye(R, dtype=dtype, device=mask.device)
    order = torch.argsort((~mask).to(torch.int8), dim=1, stable=True)
    return eye[order]
