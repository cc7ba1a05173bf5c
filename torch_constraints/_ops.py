"""Small tensor helpers shared by the models and objectives."""

from __future__ import annotations

import torch
from torch import Tensor


def sum_last(x: Tensor, keepdim: bool = False) -> Tensor:
    """``x.sum(-1)``; over a last dimension of at most 4 as sequential adds.

    The value is the same (torch adds so few elements in order; ``tests/test_objectives_metrics``
    checks it) at a fraction of the cost: the reduction kernel is slow on many short rows
    (design notes, "sum_last / one-row projections").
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


# Batched CPU LU factorisations of matrices larger than this run concurrently, one LAPACK call
# per thread, and MKL's getrf is not safe so (pytorch/pytorch#142815, open): with several torch
# threads such batches can fail or hang (design notes, "Serial LU above 14x14 (pytorch#142815)").
_LU_SERIAL_ABOVE = 14


def linear_solve(A: Tensor, B: Tensor) -> Tensor:
    """``torch.linalg.solve(A, B)`` for ``A (..., n, n)``, ``B (..., n, k)`` (batch dimensions
    broadcast), one matrix of ``A`` at a time where torch's batched CPU LU is unsafe (see
    ``_LU_SERIAL_ABOVE``). Each matrix is factored once, as in the batched call, and the
    values are the batched call's to the bit (checked in ``tests/test_objectives_metrics``)."""
    n = A.shape[-1]
    if A.ndim == 2 or n <= _LU_SERIAL_ABOVE or A.device.type != "cpu" or torch.get_num_threads() == 1:
        return torch.linalg.solve(A, B)
    batch = torch.broadcast_shapes(A.shape[:-2], B.shape[:-2])
    A = A.reshape((1,) * (len(batch) + 2 - A.ndim) + A.shape)
    k = len(batch)  # A varies over batch[:k] only: B's extra batch shares each factorisation
    while k and A.shape[k - 1] == 1:
        k -= 1
    lead = batch[:k]
    A_f = A.expand(*lead, *A.shape[k:]).reshape(-1, n, n)
    B_f = B.expand(*batch, *B.shape[-2:]).reshape(-1, *batch[k:], *B.shape[-2:])
    out = torch.stack([torch.linalg.solve(A_f[i], B_f[i]) for i in range(A_f.shape[0])])
    return out.reshape(*batch, *B.shape[-2:])
