"""Validation splits and the model-selection subsample.

Every model selection of the library (step 1's RBF width and start, the row model, the ridge,
the refit's basis) scores candidates on held-out points. The splits are seeded and the same for
every problem of a batch, so a problem's result does not depend on the batch it is in; with
``groups`` (e.g. the trajectory of each sample) whole groups are held out together, so that
held-out points are never neighbours in time of training points (which would let a fit of ``u``
itself pass as ``u_ns``).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor

__all__ = ["split_masks", "folds", "selection_points", "subset", "at_points", "ordered_like_trajectories"]

#: :func:`ordered_like_trajectories`: consecutive states and actions this much closer than
#: points half the data apart (medians), and at least this many points to judge (independent
#: points in one dimension come below the ratio in 0.4 % of 16-point sets, 0 of 20 000 at 30)
TRAJECTORY_RATIO, TRAJECTORY_MIN_POINTS = 0.3, 20


def _consecutive_ratio(Y: Tensor) -> Tensor:
    N = Y.shape[1]
    step = (Y[:, 1:] - Y[:, :-1]).norm(dim=-1).median(1).values
    far = (Y - Y.roll(N // 2, dims=1)).norm(dim=-1).median(1).values
    return step / far.clamp_min(torch.finfo(Y.dtype).tiny)


def ordered_like_trajectories(X: Tensor, U: Tensor) -> Tensor:
    """Whether the observations of each problem (``X (B, N, P)``, ``U (B, N, Q)``) are in
    trajectory order ``(B,)``: consecutive states *and* consecutive actions are closer than
    :data:`TRAJECTORY_RATIO` of points half the data apart (medians). Without ``groups`` the
    held-out points of such data are neighbours in time of training points, which predict the
    task motion as well as the null-space motion, so held-out readings do not test §III's
    assumption (``b`` varies between the observations at a state)."""
    B, N, _ = X.shape
    if N < TRAJECTORY_MIN_POINTS:
        return torch.zeros(B, dtype=torch.bool, device=X.device)
    return (_consecutive_ratio(X) < TRAJECTORY_RATIO) & (_consecutive_ratio(U) < TRAJECTORY_RATIO)


def _val_orders(N: int, seed: int, groups: Tensor | None) -> Tensor:
    """A seeded random order of the points ``(N,)``; with ``groups`` whole groups stay
    together."""
    g = torch.Generator().manual_seed(seed + 7919)
    if groups is None:
        return torch.randperm(N, generator=g)
    ids, inv = torch.unique(groups.cpu(), return_inverse=True)
    rank = torch.randperm(len(ids), generator=g)[inv]  # a random rank per group
    return torch.argsort(rank * N + torch.arange(N), stable=True)


def _val_mask(N: int, idx: Tensor, like: Tensor) -> Tensor:
    val = torch.zeros(N, dtype=like.dtype)
    val[idx] = 1
    return val


def split_masks(
    B: int, N: int, frac: float, seed: int, like: Tensor, groups: Tensor | None = None
) -> tuple[Tensor, Tensor]:
    """Deterministic train/validation 0-1 weights ``(B, N)`` (same split for every problem),
    a ``frac`` share of the points (or of the groups, at least one) held out."""
    perm = _val_orders(N, seed, groups)
    if groups is None:
        idx = perm[: max(1, int(round(frac * N)))]
    else:
        gid = torch.unique_consecutive(groups.cpu()[perm], return_inverse=True)[1]
        idx = perm[gid < max(1, int(round(frac * (int(gid.max()) + 1))))]
    val = _val_mask(N, idx, like).to(like.device).expand(B, N)
    return 1 - val, val


def folds(
    B: int, N: int, n_folds: int, frac: float, seed: int, like: Tensor, groups: Tensor | None = None
) -> list[tuple[Tensor, Tensor]]:
    """Train/validation weights ``(B, N)``: one split with a ``frac`` validation share, or
    ``n_folds``-fold cross-validation (the same partition for every problem); with ``groups``
    whole groups are held out together."""
    if n_folds <= 1:
        return [split_masks(B, N, frac, seed, like, groups)]
    perm = _val_orders(N, seed, groups)
    if groups is None:
        parts = [perm[f::n_folds] for f in range(n_folds)]
    else:
        gid = torch.unique_consecutive(groups.cpu()[perm], return_inverse=True)[1]
        parts = [perm[gid % n_folds == f] for f in range(n_folds)]
    out = []
    for idx in parts:
        val = _val_mask(N, idx, like).to(like.device).expand(B, N)
        out.append((1 - val, val))
    return out


def selection_points(
    N: int, select_points: int | None, seed: int, groups: Tensor | None, device
) -> Tensor | None:
    """Indices of the points that model selection uses (``None``: all of them).

    Above ``select_points`` points, the choices of step 1 (RBF width and start) and of the
    row model are made on a seeded subsample — whole ``groups`` when given, so that
    validation still holds out whole trajectories — and only the final fits use every
    point: selection then costs the same at any ``N`` and training stays linear in ``N``.
    """
    if select_points is None or N <= select_points:
        return None
    g = torch.Generator().manual_seed(seed + 104729)
    if groups is None:
        idx = torch.randperm(N, generator=g)[:select_points]
    else:
        ids, inv, counts = torch.unique(groups, return_inverse=True, return_counts=True)
        order = torch.randperm(len(ids), generator=g)
        n_groups = int((counts[order].cumsum(0) < select_points).sum()) + 1
        n_groups = max(2, min(n_groups, len(ids)))
        chosen = torch.zeros(len(ids), dtype=torch.bool)
        chosen[order[:n_groups]] = True
        idx = chosen[inv].nonzero().squeeze(1)
    return idx.sort().values.to(device)


def at_points(t: Tensor | None, sub: Tensor | None) -> Tensor | None:
    """The points ``sub`` (dim 1) of a per-point tensor ``(B, N, ...)``; all for ``None``."""
    return t if t is None or sub is None else t[:, sub]


def subset(idx: Tensor) -> Callable[[Tensor | None], Tensor | None]:
    """Picks the problems ``idx`` of per-problem tensors (``None`` stays ``None``)."""
    return lambda t: None if t is None else t[idx]
