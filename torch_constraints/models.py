"""The learnt models: the null-space component (§III-A) and the constraint rows (Alg. 1/2).

Both are ``nn.Module``s for ``B`` independent problems (batch dimension first); ``select`` and
``cat`` take problems out of a batch and join batches. The residuals that fit them are in
:mod:`torch_constraints.learn.residuals`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
from torch import Tensor, nn

from .basis import RBFBasis
from .objectives import row_space_projector
from .spherical import append_row

__all__ = ["NullSpaceComponent", "ConstraintModel"]


class NullSpaceComponent(nn.Module):
    """``u_ns(x) = W^T beta(x)`` (§III-A), fitted by eq. (6).

    Args:
        basis: the RBF features.
        weight: ``(B, M, Q)`` weights, in units of ``U / scale``.
        scale: ``(B,)`` the scale of ``U`` the weights were fitted in (the library normalises
            ``U`` to unit RMS so that tolerances are scale-free).
    """

    scale: Tensor

    def __init__(self, basis: RBFBasis, weight: Tensor, scale: Tensor):
        super().__init__()
        self.basis = basis
        self.weight = nn.Parameter(weight)
        self.register_buffer("scale", scale)

    def forward(self, X: Tensor) -> Tensor:
        """``u_ns (B, N, Q)`` at ``X (B, N, P)``."""
        return (self.basis(X) @ self.weight) * self.scale[:, None, None]

    def select(self, idx: Tensor | slice) -> NullSpaceComponent:
        """The problems ``idx`` of the batch, as a new module (copies)."""
        return NullSpaceComponent(
            self.basis.select(idx), self.weight.detach()[idx].clone(), self.scale[idx].clone()
        )

    @staticmethod
    def cat(models: Sequence[NullSpaceComponent]) -> NullSpaceComponent:
        """The batches of ``models`` joined, in order (bases of fewer functions padded,
        :meth:`RBFBasis.padded`, with zero weights)."""
        M = max(m.basis.num_basis for m in models)
        return NullSpaceComponent(
            RBFBasis.cat([m.basis.padded(M) for m in models]),
            torch.cat([pad_rows(m.weight.detach(), M) for m in models]),
            torch.cat([m.scale for m in models]),
        )


class ConstraintModel(nn.Module):
    """The learnt constraint ``A(x)`` of ``B`` problems: up to ``S_max`` orthonormal rows.

    Row ``s`` has angles ``theta_s(x) = W_s^T beta(x)`` (eq. 13) and lives in the orthogonal
    complement of rows ``1..s-1`` at each ``x`` (Alg. 2, or Alg. 1 in the space of candidate
    rows when ``features`` gives ``Phi(x) (B, N, R, Q)``). A row whose weights are equal across
    basis functions is state-independent (the basis sums to one). ``active (B, S_max)`` says
    which rows each problem kept; its row sums are the ranks.

    Args:
        basis: RBF features shared by all rows.
        weights: ``S_max`` tensors ``(B, M, R-1)``.
        active: ``(B, S_max)`` booleans, a prefix of ``True`` per problem.
        row_dim: ``R`` (``Q`` for Alg. 2).
        features: ``Phi``, a callable ``X (B, N, P) -> (B, N, R, Q)``; ``None`` for Alg. 2.
    """

    active: Tensor

    def __init__(
        self,
        basis: RBFBasis,
        weights: list[Tensor],
        active: Tensor,
        row_dim: int,
        features: Callable[[Tensor], Tensor] | None = None,
    ):
        super().__init__()
        self.basis = basis
        self.weights = nn.ParameterList([nn.Parameter(w) for w in weights])
        self.register_buffer("active", active)
        self.row_dim = row_dim
        self.features = features

    @property
    def ranks(self) -> Tensor:
        return self.active.sum(-1)

    def select(self, idx: Tensor | slice, max_rank: int | None = None) -> ConstraintModel:
        """The problems ``idx`` of the batch (copies), keeping the first ``max_rank`` rows
        (default: all)."""
        S = len(self.weights) if max_rank is None else max_rank
        return ConstraintModel(
            self.basis.select(idx),
            [w.detach()[idx].clone() for w in list(self.weights)[:S]],
            self.active[idx, :S].clone(),
            self.row_dim,
            self.features,
        )

    @staticmethod
    def cat(models: Sequence[ConstraintModel]) -> ConstraintModel:
        """The batches of ``models`` joined, in order; rows past a model's last are padded with
        zero weights and marked inactive."""
        S = max(len(c.weights) for c in models)
        weights = []
        for s in range(S):
            like = next(c.weights[s] for c in models if len(c.weights) > s).detach()
            parts = [
                c.weights[s].detach()
                if len(c.weights) > s
                else like.new_zeros(len(c.active), *like.shape[1:])
                for c in models
            ]
            weights.append(torch.cat(parts))
        active = torch.cat([pad_rows(c.active, S, False) for c in models])
        first = models[0]
        return ConstraintModel(
            RBFBasis.cat([c.basis for c in models]), weights, active, first.row_dim, first.features
        )

    def selection(self, X: Tensor) -> Tensor:
        """The rows ``(B, N, S_max, R)`` (zero where a problem's rank is below ``S_max``)."""
        B, N = X.shape[:2]
        beta = self.basis(X) if len(self.weights) else None
        rows = X.new_zeros(B, N, 0, self.row_dim)
        for W in self.weights:
            rows = append_row(rows, beta @ W)
        return rows * self.active[:, None, :, None].to(rows.dtype)

    def constraint(self, X: Tensor) -> Tensor:
        """``A (B, N, S_max, Q)``: the rows (Alg. 2) or ``Lam Phi`` (Alg. 1), zero-padded."""
        Lam = self.selection(X)
        if self.features is None:
            return Lam
        return Lam @ self.features(X)

    def projection(self, X: Tensor) -> Tensor:
        """Eq. (3): ``N = I - A^+ A``, ``(B, N, Q, Q)``."""
        A = self.constraint(X)
        Q = A.shape[-1]
        eye = torch.eye(Q, dtype=A.dtype, device=A.device)
        if self.features is None:
            return eye - A.transpose(-1, -2) @ A
        return eye - row_space_projector(A)


def pad_rows(t: Tensor, S: int, value=0) -> Tensor:
    """``t (B, s, ...)`` padded along dim 1 to ``S`` with ``value``."""
    pad = t.new_full((t.shape[0], S - t.shape[1], *t.shape[2:]), value)
    return torch.cat([t, pad], 1)
