"""Error measures of §III-E: NPPE (eq. 14), NPOE (eq. 15), NNCE (eq. 16); and, for a learnt
null-space policy, NUPE and NCPE (Howard et al. 2009).

All are normalised by ``N sigma_u^2`` where ``sigma_u^2`` is the *total* variance of the observed
actions ``U`` on the evaluated set: ``mean_n ||u_n - mean(u)||^2`` (the sum over dimensions of
the per-dimension population variances). Shapes: ``(..., N, Q)`` vectors and ``(..., N, Q, Q)``
projections; leading batch dimensions are kept.
"""

from __future__ import annotations

from torch import Tensor

from ._ops import mv

__all__ = ["total_variance", "nppe", "npoe", "nnce", "nupe", "ncpe"]


def total_variance(U: Tensor) -> Tensor:
    """``sigma_u^2 = mean_n ||u_n - mean(u)||^2`` of ``U (..., N, Q)``."""
    return (U - U.mean(-2, keepdim=True)).square().sum(-1).mean(-1)


def nppe(N_true: Tensor, N_learnt: Tensor, pi: Tensor, U: Tensor) -> Tensor:
    """Eq. (14): ``1/(N sigma_u^2) sum_n ||N_n pi_n - N~_n pi_n||^2``."""
    err = mv(N_true, pi) - mv(N_learnt, pi)
    return err.square().sum(-1).mean(-1) / total_variance(U)


def npoe(N_learnt: Tensor, U_ns: Tensor, U_ts: Tensor, U: Tensor) -> Tensor:
    """Eq. (15): ``1/(N sigma_u^2) sum_n ||u_ns - N~ u_ns||^2 + ||N~ u_ts||^2`` with the *true*
    components ``U_ns``, ``U_ts``; zero only if ``N~`` satisfies eq. (10) exactly."""
    e = (U_ns - mv(N_learnt, U_ns)).square().sum(-1) + mv(N_learnt, U_ts).square().sum(-1)
    return e.mean(-1) / total_variance(U)


def nnce(U_ns_true: Tensor, U_ns_learnt: Tensor, U: Tensor) -> Tensor:
    """Eq. (16): ``1/(N sigma_u^2) sum_n ||u_ns_n - u~_ns_n||^2``."""
    return (U_ns_true - U_ns_learnt).square().sum(-1).mean(-1) / total_variance(U)


def nupe(pi: Tensor, pi_learnt: Tensor) -> Tensor:
    """Normalised unconstrained policy error: ``1/(N sigma_pi^2) sum_n ||pi_n - pi~_n||^2``, with
    ``sigma_pi^2`` the total variance of the *true* policy on the evaluated set (as in the
    constraint-consistent learning literature; eq. 14-16 use that of ``U``). It includes the
    part of ``pi`` that no constraint of the data reveals."""
    return (pi - pi_learnt).square().sum(-1).mean(-1) / total_variance(pi)


def ncpe(N_true: Tensor, pi: Tensor, pi_learnt: Tensor) -> Tensor:
    """Normalised constrained policy error: ``1/(N sigma_pi^2) sum_n ||N_n (pi_n - pi~_n)||^2``
    with the *true* projection ``N``: the error that shows in constrained motion."""
    return mv(N_true, pi - pi_learnt).square().sum(-1).mean(-1) / total_variance(pi)
