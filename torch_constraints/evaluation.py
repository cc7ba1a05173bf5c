"""Evaluation of a learnt model against ground truth (§III-E, eq. 14–16), optionally logged to
the model's tensorboard run."""

from __future__ import annotations

import os
from typing import TYPE_CHECKING, Any

import torch
from torch import Tensor

from .checks import as_tensor
from .metrics import ncpe, nnce, npoe, nppe, nupe
from .model import LearnedConstraints
from .monitor import EVAL_METRICS
from .objectives import eq10

if TYPE_CHECKING:
    from .ensemble import ConstraintEnsemble

__all__ = ["evaluate"]


@torch.no_grad()
def eq10_per_point(U_ns: Tensor, U: Tensor, Nm: Tensor) -> Tensor:
    """Eq. (10) of ``u~_ns`` and ``N~`` on ``U (B, N, Q)``, per point and in units of the mean
    ``||u||^2``: ``sum_n (...) / (N mean_n ||u_n||^2)`` ``(B,)``. The library's one unit for
    eq. (10): ``fit`` and ``evaluate`` (CLI), :func:`evaluate` (``"eq10"``), tensorboard
    (``rank/eq10``, ``hparam/eq10``) and ``LearnedConstraints.eq10 / N`` on the training data."""
    return eq10(U_ns, U - U_ns, Nm) / U.square().sum(-1).sum(-1)


def evaluate(
    model: LearnedConstraints | ConstraintEnsemble,
    X: Any,
    U: Any,
    *,
    N: Any = None,
    pi: Any = None,
    u_ns: Any = None,
    u_ts: Any = None,
    log_dir: str | os.PathLike | bool | None = None,
    step: int = 0,
) -> dict[str, torch.Tensor]:
    """Rank and the error measures that the given ground truth allows.

    ``NPPE`` (eq. 14) needs the true projection ``N (.., N, Q, Q)`` and policy ``pi``;
    ``NPOE`` (eq. 15) the true ``u_ns`` (``u_ts`` defaults to ``U - u_ns``); ``NNCE`` (eq. 16)
    the true ``u_ns`` and a model with a step-1 estimate; ``NUPE``/``NCPE`` (see
    :mod:`torch_constraints.metrics`) ``N`` and ``pi`` and a model with a learnt policy.
    ``eq10`` (a model with a step-1 estimate): :func:`eq10_per_point`, no truth needed.
    Shapes follow the model (batched or not); values are tensors (per problem when batched).
    A :class:`~torch_constraints.ConstraintEnsemble` is evaluated through its projection and
    its members' mean ``u~_ns``.

    ``log_dir``: a folder, or ``True`` for the run the model was trained in (``model.run_dir``):
    the values are written there as ``eval/<name>`` scalars at ``step``, and NPPE/NPOE/NNCE as
    the HParams metrics ``hparam/<name>`` at ``step + 1`` (after training's placeholder at 0).
    """
    from .ensemble import ConstraintEnsemble

    ensemble = isinstance(model, ConstraintEnsemble)
    if not isinstance(model, LearnedConstraints) and not ensemble:
        raise TypeError(
            f"model must be a LearnedConstraints or ConstraintEnsemble, got {type(model).__name__}"
        )
    single = model.members[0] if ensemble else model
    dt, dev = model.dtype, model.device
    Xt = single.batch_states(X)
    want = Xt.shape[:2]
    if ensemble:  # one problem: its projection, mean u~_ns (eq. 6) and rank
        out: dict[str, torch.Tensor] = {"rank": torch.tensor(model.rank)}
        has_ns = all(m.null_space_model is not None for m in model.used)
        N_learnt = model.projection(Xt[0])[None]
        ns_fn = (lambda Z: model.null_space_component(Z[0])[None]) if has_ns else None
        policy_fn = None
    else:
        out = {"rank": model.ranks if model.batched else model.ranks[0]}
        N_learnt = model.constraint_model.projection(Xt)
        ns_fn, policy_fn = model.null_space_model, model.policy_model

    def arr(name, v, tail):
        if v is None:
            return None
        t = as_tensor(name, v, dt, dev)
        t = t if model.batched else t[None]
        if t.shape[:2] != want or t.shape[2:] != tail:
            shape = tuple(want if model.batched else want[1:]) + tail
            raise ValueError(
                f"{name} must have shape {shape}, got {tuple(t.shape[0 if model.batched else 1 :])}"
            )
        if not bool(torch.isfinite(t).all()):
            raise ValueError(f"{name} contains NaN or Inf")
        return t

    Q = single.config["action_dim"]
    Ut = arr("U", U, (Q,))
    Nt, pit = arr("N", N, (Q, Q)), arr("pi", pi, (Q,))
    unst, utst = arr("u_ns", u_ns, (Q,)), arr("u_ts", u_ts, (Q,))
    if (Nt is None) != (pit is None):
        raise ValueError("NPPE needs both N and pi")
    sq = (lambda t: t) if model.batched else (lambda t: t[0])
    if Nt is not None:
        out["NPPE"] = sq(nppe(Nt, N_learnt, pit, Ut))
    if pit is not None and policy_fn is not None:
        pi_l = policy_fn(Xt)
        out["NUPE"] = sq(nupe(pit, pi_l))
        out["NCPE"] = sq(ncpe(Nt, pit, pi_l))
    if ns_fn is not None:  # truth-free: eq. (10) with the model's own u~_ns
        with torch.no_grad():
            out["eq10"] = sq(eq10_per_point(ns_fn(Xt), Ut, N_learnt))
    if unst is not None:
        out["NPOE"] = sq(npoe(N_learnt, unst, Ut - unst if utst is None else utst, Ut))
        if ns_fn is not None:
            out["NNCE"] = sq(nnce(unst, ns_fn(Xt), Ut))
    out = {k: v.detach() for k, v in out.items()}  # values, not graphs (the models are nn.Modules)
    if log_dir:
        target = getattr(model, "run_dir", None) if log_dir is True else os.fspath(log_dir)
        if target is None:
            raise ValueError("log_dir=True needs a model trained with log_dir=")
        from torch.utils.tensorboard import SummaryWriter

        with SummaryWriter(log_dir=target) as w:
            for k, v in out.items():
                w.add_scalar(f"eval/{k}", float(v.double().mean()), step)
                if k in EVAL_METRICS:  # the training run's HParams metrics, after its placeholder
                    w.add_scalar(f"hparam/{k}", float(v.double().mean()), step + 1)
            P = Xt.shape[-1]
            if P == 2 and Q == 2 and (unst is not None or Nt is not None) and not ensemble:
                from .monitor import field_figure

                m0 = model if not model.batched else model[0]
                fig = field_figure(
                    m0, Xt[0], Ut[0], None if unst is None else unst[0], None if Nt is None else Nt[0]
                )
                w.add_figure("figures/field_vs_truth", fig, step)
    return out
