"""What the state predicts of ``u``: held-out residuals of regressions of ``u`` on RBFs.

The method's identifying assumptions (§III: the task policy ``b`` varies across observations,
the null-space policy ``pi`` is a function of the state) say where the task space is: at a
state ``x``, ``u_ns(x) = N(x) pi(x)`` is determined by ``x``, while ``u_ts = A^+ b`` varies from
observation to observation. Regressing ``u`` on RBFs of ``x`` and keeping the *held-out*
residuals (leave-one-out, or leave-one-group-out for trajectories) separates the two: the
residuals ``R`` lie in the row space of ``A`` (plus approximation error), ``F = u - R`` holds the
null-space motion (and the part of the task motion the state predicts). The closed form of
constant constraints (:mod:`~torch_constraints.learn.constant`) reads the rank off them.
"""

from __future__ import annotations

from collections.abc import Iterator

import torch
from torch import Tensor

from .._cancel import checkpoint
from ..basis import RBFBasis, length_unit, normalised_gaussians

__all__ = [
    "loo_residuals",
    "group_residuals",
    "padded_groups",
    "ridge_design",
    "candidate_bases",
    "candidate_groups",
    "pick_bases",
    "GRID_SIZES",
    "KMEANS_SIZES",
]

#: candidate basis sizes: grids for P <= 2 (cells and edge-to-edge), k-means otherwise; sizes
#: above a third of the points are skipped
GRID_SIZES = (16, 36, 64, 100)
KMEANS_SIZES = (20, 50, 100, 200)
#: :func:`candidate_groups`: the features of one group of widths stay below this (cache-sized:
#: Table I's 150-problem call was slower with all 14 widths of a placement at once)
GROUP_BYTES = 2 * 2**20
#: :func:`group_residuals`: the groups' blocks solved together stay below this
GROUP_SOLVE_BYTES = 32 * 2**20


def loo_residuals(beta: Tensor, U: Tensor, groups: Tensor | None, ridge: float = 0.0) -> Tensor:
    """Leave-one-out residuals ``(B, N, Q)`` of the least-squares fit of ``U`` on ``beta``:
    ``r_n / (1 - h_nn)`` (``h`` the hat matrix's diagonal, never formed as ``N x N``); with
    ``groups`` leave-one-group-out, ``(I - H_gg)^+ r_g`` (:func:`group_residuals`).

    ``Ub``: the ``Q`` of ``beta = Q R``, untruncated — these residuals rank candidate bases.
    ``ridge > 0``: of the ridge regression instead (:func:`ridge_design`; ``Ub`` the first
    ``N`` rows of the augmented design's ``Q``, so that ``H = Ub Ub^T`` is the ridge hat
    matrix and the same held-out formulas hold)."""
    N = beta.shape[1]
    Ub = torch.linalg.qr(beta)[0] if ridge == 0 else torch.linalg.qr(ridge_design(beta, ridge))[0][:, :N]
    R = U - Ub @ (Ub.transpose(1, 2) @ U)
    if groups is None:
        h = Ub.square().sum(-1)
        return R / (1 - h).clamp_min(1e-12)[..., None]
    return group_residuals(Ub, R, groups)


def group_residuals(Ub: Tensor, R: Tensor, groups: Tensor) -> Tensor:
    """Leave-one-group-out residuals ``(I - H_gg)^+ r_g`` from the fit's residuals ``R (B, N,
    Q)`` and ``Ub (B, N, M)`` (``H = Ub Ub^T``). Each group's ``n x n`` block of ``H``, all
    groups of a chunk in one batched solve (groups padded to one length by zero rows, which
    leave the other rows' solution unchanged); where a group has more points than the basis
    has functions, the ``M x M`` form ``r_g + Ub_g (I - Ub_g^T Ub_g)^+ Ub_g^T r_g`` instead.
    ``lstsq``, not ``solve``: ``I - H_gg`` is singular when one group holds all the data."""
    B, N, M = Ub.shape
    Q = R.shape[-1]
    # gelsd (SVD): the CPU default gelsy gave different bits from call to call; CUDA has gels only
    driver = "gelsd" if R.device.type == "cpu" else None
    idx, pos = padded_groups(groups, R.device)
    n = idx.shape[1]
    out = R.clone()
    if n > M:
        eye = torch.eye(M, dtype=R.dtype, device=R.device)
        for i, p in zip(idx, pos, strict=True):  # one group at a time: O(B M^2)
            idx_g = i[p]
            checkpoint()
            Ug, Rg = Ub[:, idx_g], R[:, idx_g]
            corr = torch.linalg.lstsq(eye - Ug.transpose(1, 2) @ Ug, Ug.transpose(1, 2) @ Rg, driver=driver)
            out[:, idx_g] = Rg + Ug @ corr.solution
        return out
    G = idx.shape[0]
    Ubp = torch.cat([Ub, Ub.new_zeros(B, 1, M)], 1)
    Rp = torch.cat([R, R.new_zeros(B, 1, Q)], 1)
    eye = torch.eye(n, dtype=R.dtype, device=R.device)
    per = max(1, GROUP_SOLVE_BYTES // max(1, B * n * max(n, M) * R.element_size()))
    for s in range(0, G, per):
        checkpoint()
        ii, pp = idx[s : s + per], pos[s : s + per]
        Ug = Ubp[:, ii]  # (B, g, n, M)
        sol = torch.linalg.lstsq(eye - Ug @ Ug.transpose(-1, -2), Rp[:, ii], driver=driver).solution
        out[:, ii[pp]] = sol[:, pp]
    return out


def padded_groups(groups: Tensor, device: torch.device) -> tuple[Tensor, Tensor]:
    """The points of each group ``(G, n)`` (groups in label order, points in data order),
    padded to the largest group's ``n`` with index ``N`` (a zero row the caller appends), and
    which entries are points ``(G, n)``."""
    N = groups.shape[0]
    order = torch.argsort(groups, stable=True)
    counts = torch.unique_consecutive(groups[order], return_counts=True)[1].to(device)
    idx = torch.full((len(counts), int(counts.max())), N, dtype=torch.long, device=device)
    pos = torch.arange(idx.shape[1], device=device)[None] < counts[:, None]
    idx[pos] = order.to(device)
    return idx, pos


def ridge_design(beta: Tensor, ridge: float | Tensor) -> Tensor:
    """``[beta; sqrt(lam) I]`` ``(B, N + M, M)``: least squares on it is ridge regression on
    ``beta`` with ``lam = ridge * tr(beta^T beta) / M`` per problem (relative to the mean
    squared column norm, so ``ridge`` is scale-free); ``ridge``: a number or ``(B,)``."""
    B, N, M = beta.shape
    # over the points first: a sum over both axes at once vectorises by the problem's memory
    # offset, so a problem's bits would depend on its batch
    tr = beta.square().sum(1).sum(-1)
    lam = torch.as_tensor(ridge, dtype=beta.dtype, device=beta.device) * tr / M
    eye = torch.eye(M, dtype=beta.dtype, device=beta.device)
    return torch.cat([beta, lam.sqrt()[:, None, None] * eye], 1)


def candidate_bases(
    X: Tensor, sizes: tuple[int, ...], centres: str, seed: int, widths: tuple[float, ...]
) -> Iterator[tuple[RBFBasis, Tensor]]:
    """``(basis, beta at X)`` for every size, placement and width factor: for ``P <= 2`` and a
    size ``k**P`` the grid and the grid of cell midpoints (unless ``centres="kmeans"``), else
    ``centres`` (``"auto"``: k-means). One distance matrix per placement: widths rescale it."""
    for cands, betas in candidate_groups(X, sizes, centres, seed, widths, max_bytes=0):
        yield cands[0], betas[0]


def candidate_groups(
    X: Tensor,
    sizes: tuple[int, ...],
    centres: str,
    seed: int,
    widths: tuple[float, ...],
    max_bytes: int = GROUP_BYTES,
) -> Iterator[tuple[list[RBFBasis], Tensor]]:
    """:func:`candidate_bases` in groups of widths of one placement: ``(bases, beta (W, B, N, M))``,
    as many widths at a time as fit in ``max_bytes`` (at least one), in the same order. The
    same values to the bit as one width at a time; the caller batches its work over them."""
    P = X.shape[-1]
    B, N = X.shape[:2]
    for M in sizes:
        grid = P <= 2 and round(M ** (1.0 / P)) ** P == M and centres != "kmeans"
        for c in ("grid", "cells") if grid else (centres,):
            base = RBFBasis.fit(X, M, c, seed=seed)
            unit = length_unit(base.width)[:, None, None]
            d2 = torch.cdist(base.scaled(X) / unit, base.scaled(base.centres) / unit).square()
            per = max(1, max_bytes // max(1, B * N * M * X.element_size()))
            for s in range(0, len(widths), per):
                ws = widths[s : s + per]
                cands = [RBFBasis(base.centres, base.width * w, base.scale) for w in ws]
                wid = torch.stack([cand.width for cand in cands])  # (W, B)
                betas = normalised_gaussians(d2, wid, unit)
                if not bool(torch.isfinite(betas).all()):
                    betas = torch.stack(
                        [
                            b if bool(torch.isfinite(b).all()) else cand(X)
                            for cand, b in zip(cands, betas, strict=True)
                        ]
                    )
                yield cands, betas


def pick_bases(cands: list[RBFBasis], pick: Tensor) -> RBFBasis:
    """Per problem ``b`` the basis ``cands[pick[b]]``, as one batched basis (smaller ones padded
    with far centres, :meth:`RBFBasis.padded`)."""
    used = sorted(set(pick.tolist()))
    M = max(cands[i].num_basis for i in used)
    first = cands[used[0]].padded(M)
    centres, width, scale = first.centres.clone(), first.width.clone(), first.scale.clone()
    for i in used[1:]:
        c, m = cands[i].padded(M), pick == i
        centres[m], width[m], scale[m] = c.centres[m], c.width[m], c.scale[m]
    return RBFBasis(centres, width, scale)
