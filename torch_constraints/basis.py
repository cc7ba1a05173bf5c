"""Normalised Gaussian radial basis functions (paper §III-D.1, §IV).

The paper models every state-dependent quantity as ``W^T beta(x)`` with

.. math::
    \\beta_m(x) = \\frac{K(x - c_m)}{\\sum_{i=1}^M K(x - c_i)}, \\qquad
    K(d) = \\exp\\left(-\\frac{\\lVert d \\rVert^2}{2\\sigma^2}\\right),

centres ``c_m`` on a grid (the toy example, §IV-A) or by k-means (the arm and the hand,
§IV-B/C), and the width ``sigma`` "according to the distance between the centres".
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from ._cancel import checkpoint
from .choices import CENTRES, check_choice

__all__ = ["RBFBasis", "grid_centres", "kmeans_centres"]

# Lengths within [2**-40, 2**40] are used as given; outside it (X in 1e-30 m, say) distances are
# measured in units of a power of two, which is exact, so that squares neither under- nor
# overflow. Inside it nothing is rescaled: results are bitwise those of the plain formulas.
_SAFE_EXP = 40


def length_unit(length: Tensor) -> Tensor:
    """The power of two in which lengths ``(B,)`` are measured: 1 inside ``[2^-40, 2^40]``,
    else ``2^floor(log2 length)`` (a zero or non-finite length keeps 1)."""
    e = torch.floor(torch.log2(length))
    ok = torch.isfinite(e) & (e.abs() > _SAFE_EXP)
    return torch.where(ok, torch.exp2(torch.where(ok, e, torch.zeros_like(e))), torch.ones_like(length))


def normalised_gaussians(d2: Tensor, width: Tensor, unit: Tensor) -> Tensor:
    """``beta (B, N, M)`` from squared distances ``d2`` measured in ``unit (B, 1, 1)`` and widths
    ``(B,)`` (or ``(W, B)``: ``beta (W, B, N, M)``, one per width): a softmax, so no underflow far
    from every centre."""
    return torch.softmax(-d2 / (2 * (width[..., None, None] / unit) ** 2), dim=-1)


def grid_centres(X: Tensor, M: int, cells: bool = False) -> Tensor:
    """Centres on a regular grid over the data's bounding box.

    Args:
        X: states ``(B, N, P)``.
        M: number of centres; must be ``k**P`` for an integer ``k``.
        cells: ``False``: ``k`` points per axis from the box's lower to its upper edge (the
            library's grid); ``True``: the midpoints of ``k`` equal cells per axis (no centre on
            the box's boundary; spacing ``span / k`` instead of ``span / (k - 1)``).

    Returns:
        centres ``(B, M, P)``.
    """
    P = X.shape[-1]
    k = round(M ** (1.0 / P))
    if k**P != M:
        raise ValueError(f"centres='grid' or 'cells' needs M = k**P basis functions; got M={M} for P={P}")
    lo, hi = X.amin(dim=-2), X.amax(dim=-2)  # (B, P)
    # A degenerate axis (constant coordinate) still gets distinct, harmless centres.
    span = torch.where(hi - lo > 0, hi - lo, torch.ones_like(hi))
    if cells:
        t = (torch.arange(k, dtype=X.dtype, device=X.device) + 0.5) / k
    else:
        t = torch.linspace(0.0, 1.0, k, dtype=X.dtype, device=X.device) if k > 1 else X.new_full((1,), 0.5)
    unit = torch.cartesian_prod(*([t] * P)).reshape(M, P)  # (M, P) in [0, 1]^P
    return lo[:, None, :] + span[:, None, :] * unit


def kmeans_centres(X: Tensor, M: int, seed: int = 0, iters: int = 50) -> Tensor:
    """Batched k-means (k-means++ seeding, Lloyd iterations, bounded).

    Args:
        X: states ``(B, N, P)``.
        M: number of centres.
        seed: seed of the k-means++ draws (results are deterministic for a seed).
        iters: maximum number of Lloyd iterations.

    Returns:
        centres ``(B, M, P)``.
    """
    B, N, P = X.shape
    # Uniform draws shared by all problems, mapped through each problem's own k-means++
    # distribution: a problem's centres do not depend on the other problems in the batch.
    gen = torch.Generator(device="cpu").manual_seed(seed)
    draws = torch.rand(M, generator=gen, dtype=torch.float64).to(X.device)
    ar = torch.arange(B, device=X.device)

    def pick(w: Tensor, u: Tensor) -> Tensor:
        c = torch.cumsum(w.double(), -1)
        c = torch.where(
            c[:, -1:] > 0,
            c / c[:, -1:].clamp_min(1e-300),
            torch.linspace(1 / N, 1, N, dtype=torch.float64, device=X.device).expand(B, N),
        )
        return torch.searchsorted(c, u.expand(B, 1).contiguous()).clamp_max(N - 1).squeeze(-1)

    first = pick(X.new_ones(B, N), draws[0])
    C = X[ar, first][:, None, :]  # (B, 1, P)
    d2 = ((X - C) ** 2).sum(-1)  # (B, N)
    for m in range(1, M):
        nxt = pick(d2.clamp_min(0), draws[m])
        c = X[ar, nxt][:, None, :]
        C = torch.cat([C, c], dim=1)
        d2 = torch.minimum(d2, ((X - c) ** 2).sum(-1))
    for _ in range(iters):
        checkpoint()  # k-means of a large batch: a split batch's worker stops here
        lab = torch.cdist(X, C).argmin(-1)  # (B, N)
        onehot = torch.nn.functional.one_hot(lab, M).to(X.dtype)  # (B, N, M)
        cnt = onehot.sum(1)  # (B, M)
        newC = torch.einsum("bnm,bnp->bmp", onehot, X) / cnt.clamp_min(1)[..., None]
        newC = torch.where(cnt[..., None] > 0, newC, C)  # empty clusters keep their centre
        if torch.allclose(newC, C, rtol=0, atol=1e-12 * (1 + C.abs().max().item())):
            C = newC
            break
        C = newC
    return C


#: a state column narrower than the widest by more than this factor is rescaled (other units)
UNIT_RATIO = 8.0


def state_scale(X: Tensor) -> Tensor:
    """Per-column divisors ``(B, P)`` of states ``X (B, N, P)``: the power of two nearest each
    column's spread (max - min) relative to the widest column's, for columns more than
    :data:`UNIT_RATIO` narrower than the widest (a column in millimetres beside others in
    metres, radians beside degrees); 1 for the others and for constant columns. Dividing by a
    power of two is exact in floating point, and data of comparable ranges are used as given
    (the isotropic RBFs of the paper)."""
    spread = X.amax(-2) - X.amin(-2)
    ref = spread.amax(-1, keepdim=True)
    ok = (spread > 0) & (ref > 0) & torch.isfinite(spread)
    ratio = torch.where(ok, spread / torch.where(ref > 0, ref, 1), torch.ones_like(spread))
    e = torch.where(ratio < 1 / UNIT_RATIO, torch.round(torch.log2(ratio)), torch.zeros_like(ratio))
    return torch.exp2(e)


def mean_centre_distance(C: Tensor) -> Tensor:
    """Mean distance between distinct centres, ``(B, M, P) -> (B,)``."""
    M = C.shape[-2]
    if M < 2:
        return C.new_ones(C.shape[0])
    D = torch.cdist(C, C)
    return D.sum((-1, -2)) / (M * (M - 1))


class RBFBasis(nn.Module):
    """Normalised Gaussian RBF features ``beta(x)`` for ``B`` independent problems.

    Centres ``(B, M, P)`` and widths ``(B,)`` are buffers, so ``.to()`` and ``state_dict()``
    carry them. ``M = 1`` gives the constant feature ``beta(x) = 1`` (a state-independent model).

    Args:
        centres: ``(B, M, P)`` tensor of centres.
        width: ``(B,)`` kernel widths ``sigma``.

    Example:
        >>> X = torch.rand(1, 100, 2, dtype=torch.float64)
        >>> basis = RBFBasis.fit(X, 16, centres="grid")
        >>> basis(X).sum(-1).allclose(torch.ones(1, 100, dtype=torch.float64))
        True
    """

    centres: Tensor
    width: Tensor

    def __init__(self, centres: Tensor, width: Tensor, scale: Tensor | None = None):
        super().__init__()
        self.register_buffer("centres", centres)
        self.register_buffer("width", width)
        if scale is None:
            scale = centres.new_ones(centres.shape[0], centres.shape[-1])
        self.register_buffer("scale", scale)

    def scaled(self, X: Tensor) -> Tensor:
        """``X (B, N, P)`` in the basis's coordinates: each column divided by its ``scale``
        (a power of two, so exact; ``X`` itself where every scale is 1)."""
        if not torch.compiler.is_exporting() and bool((self.scale == 1).all()):
            return X
        return X / self.scale[:, None, :]

    @property
    def num_basis(self) -> int:
        return self.centres.shape[-2]

    @classmethod
    def fit(
        cls,
        X: Tensor,
        M: int,
        centres: str = "auto",
        seed: int = 0,
        width_scale: float = 1.0,
    ) -> RBFBasis:
        """Place ``M`` centres on the data ``X (B, N, P)`` and set the width.

        ``centres="auto"`` takes a grid when ``P <= 2`` and ``M`` is a perfect power, k-means
        otherwise; ``"cells"`` is the grid of cell midpoints (see :func:`grid_centres`). The
        width is ``width_scale`` times the mean distance between centres (§IV), measured after
        each state column is divided by its :func:`state_scale` (columns in different units
        weigh alike).
        """
        check_choice("centres", centres, CENTRES)
        P = X.shape[-1]
        if M == 1:
            C = X.mean(-2, keepdim=True)
            return cls(C, X.new_ones(X.shape[0]))
        is_power = round(M ** (1.0 / P)) ** P == M
        kind = centres
        if kind == "auto":
            kind = "grid" if (P <= 2 and is_power) else "kmeans"
        scale = state_scale(X)
        Xs = X if bool((scale == 1).all()) else X / scale[:, None, :]
        span = (Xs.amax(-2) - Xs.amin(-2)).amax(-1)
        unit = length_unit(torch.where(span > 0, span, Xs.abs().amax((-1, -2))))[:, None, None]
        Z = Xs / unit  # k-means and the width in units where squares are representable
        if kind in ("grid", "cells"):
            C = grid_centres(Z, M, cells=kind == "cells")
        else:
            C = kmeans_centres(Z, M, seed=seed)
        width = mean_centre_distance(C) * width_scale
        width = torch.where(width > 0, width, torch.ones_like(width))
        C = C * unit
        if not bool((scale == 1).all()):
            C = C * scale[:, None, :]
        return cls(C, width * unit[:, 0, 0], scale)

    def select(self, idx: Tensor | slice) -> RBFBasis:
        """The problems ``idx`` of the batch (copies)."""
        return RBFBasis(self.centres[idx].clone(), self.width[idx].clone(), self.scale[idx].clone())

    @staticmethod
    def cat(bases: Sequence[RBFBasis]) -> RBFBasis:
        """The batches of ``bases`` (all with the same ``M``) joined, in order."""
        return RBFBasis(
            torch.cat([b.centres for b in bases]),
            torch.cat([b.width for b in bases]),
            torch.cat([b.scale for b in bases]),
        )

    def padded(self, M: int) -> RBFBasis:
        """The same features with ``M`` basis functions: added centres lie so far from the
        data (``10^4`` widths beyond every centre) that their kernels underflow to zero, so
        the features of the others are unchanged (lets bases of different sizes share a
        batch; their weights are zero)."""
        extra = M - self.num_basis
        if extra <= 0:
            return self
        far = self.centres.abs().amax((-1, -2)) + 1e4 * self.width * self.scale.amax(-1)
        c = far[:, None, None].expand(-1, extra, self.centres.shape[-1])
        return RBFBasis(torch.cat([self.centres, c], 1), self.width, self.scale)

    def with_width(self, width: Tensor) -> RBFBasis:
        """The same centres and scales with other widths ``(B,)``."""
        return RBFBasis(self.centres, width, self.scale)

    def forward(self, X: Tensor) -> Tensor:
        """Features ``(B, N, M)`` of states ``X (B, N, P)``; rows sum to one."""
        if self.num_basis == 1:
            return X.new_ones(*X.shape[:-1], 1)
        unit = length_unit(self.width)[:, None, None]
        Xs, Cs = self.scaled(X) / unit, self.scaled(self.centres) / unit
        exporting = torch.compiler.is_exporting()
        mode = "use_mm_for_euclid_dist_if_necessary"  # matrix products above 25 points or centres
        if exporting:  # no branch on N in an exported program: the choice of N <= 25
            mode = "use_mm_for_euclid_dist" if self.num_basis > 25 else "donot_use_mm_for_euclid_dist"
        d2 = torch.cdist(Xs, Cs, compute_mode=mode).square()  # (B, N, M)
        beta = normalised_gaussians(d2, self.width, unit)
        if exporting:  # no data-dependent branch either (states whose d2 overflows give nan)
            return beta
        bad = ~torch.isfinite(beta).all(-1)
        if bool(bad.any()):  # so far away that d2 overflowed for every centre
            b, n = bad.nonzero(as_tuple=True)
            beta = beta.clone()
            beta[b, n] = self._far(X[b, n], b)
        return beta

    def _far(self, x: Tensor, b: Tensor) -> Tensor:
        """Features of points ``x (K, P)`` of problems ``b (K,)`` whose squared distances
        overflow: softmax logits relative to the nearest centre,
        ``-(d_m - d_min)(d_m + d_min) / (2 sigma^2)``, from overflow-free distances."""
        diff = (x[:, None, :] - self.centres[b]) / self.scale[b][:, None, :]  # (K, M, P), scaled
        big = diff.abs().amax(-1, keepdim=True)
        d = big[..., 0] * torch.where(big > 0, diff / big, torch.zeros_like(diff)).square().sum(-1).sqrt()
        d_min = d.amin(-1, keepdim=True)
        w = self.width[b][:, None]
        near, far = (d - d_min) / w, (d + d_min) / w
        return torch.softmax(torch.where(near == 0, torch.zeros_like(d), -0.5 * near * far), dim=-1)

    def extra_repr(self) -> str:
        B, M, P = self.centres.shape
        return f"batch={B}, num_basis={M}, state_dim={P}"
