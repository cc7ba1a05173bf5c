"""Small tensor helpers shared by the models and objectives."""

from __future__ import annotations

from torch import Tensor


def sum_last(x: Tensor, keepdim: bool = False) -> Tensor:
    """``x.sum(-1)``; over a last dimension of at most 4 as sequential adds.

    The value is the same (torch adds so few elements in order; ``tests/test_objectives_metrics``
    checks it) at a fraction of the cost: the reduction kernel is slow on many short rows
    (eq. 6 at Table I's 2 400 step-1 candidates: 30 -> 14 ms per linearisation).
    """
    n = x.shape[-1]
    if n == 0 or n > 4:
        return x.sum(-1, keepdim=keepdim)
    out = x[..., 0].clone() if n == 1 else x[..., 0] + x[..., 1]
    for i in range(2, n):
        out = out + x[..., i]
    return out[..., None] if keepdim else out


def mv(M: Tensor, v: Tensor) -> Tensor:
    """``M v`` over leading batch dimensions: ``M (..., I, J)``, ``v (..., J)`` -> ``(..., I)``
    (one batched matrix product; the same values as ``einsum("...ij,...j->...i")``)."""
    return (M @ v[..., None]).squeeze(-1)
