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

__all__ = ["loo_residuals", "candidate_bases", "candidate_groups", "pick_bases", "GRID_SIZES", "KMEANS_SIZES"]

#: candidate basis sizes: grids for P <= 2 (cells and edge-to-edge), k-means otherwise; sizes
#: above a third of the points are skipped
GRID_SIZES = (16, 36, 64, 100)
KMEANS_SIZES = (20, 50, 100, 200)
#: :func:`candidate_groups`: the features of one group of widths stay below this (cache-sized:
#: Table I's 150-problem call was slower with all 14 widths of a placement at once)
GROUP_BYTES = 2 * 2**20


def loo_residuals(beta: Tensor, U: Tensor, groups: Tensor | None) -> Tensor:
    """Leave-one-out residuals ``(B, N, Q)`` of the least-squares fit of ``U`` on ``beta``:
    ``r_n / (1 - h_nn)`` (``h`` the hat matrix's diagonal, never formed as ``N x N``); with
    ``groups`` leave-one-group-out, ``r_g + Ub_g (I - Ub_g^T Ub_g)^-1 Ub_g^T r_g``.

    ``Ub``: the ``Q`` of ``beta = Q R``, untruncated — these residuals rank candidate bases."""
    Ub = torch.linalg.qr(beta)[0]
    R = U - Ub @ (Ub.transpose(1, 2) @ U)
    if groups is None:
        h = Ub.square().sum(-1)
        return R / (1 - h).clamp_min(1e-12)[..., None]
    eye = torch.eye(Ub.shape[-1], dtype=U.dtype, device=U.device)
    # gelsd (SVD): the CPU default gelsy gave different bits from call to call; CUDA has gels only
    driver = "gelsd" if U.device.type == "cpu" else None
    out = R.clone()
    order = torch.argsort(groups, stable=True)
    counts = torch.unique_consecutive(groups[order], return_counts=True)[1]
    for idx in order.to(U.device).split(counts.tolist()):  # one group at a time: O(B M^2)
        checkpoint()
        Ug, Rg = Ub[:, idx], R[:, idx]
        # lstsq, not solve: I - Ub_g^T Ub_g is singular when one group holds all the data
        corr = torch.linalg.lstsq(
            eye - Ug.transpose(1, 2) @ Ug, Ug.transpose(1, 2) @ Rg, driver=driver
        ).solution
        out[:, idx] = Rg + Ug @ corr
    return out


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
