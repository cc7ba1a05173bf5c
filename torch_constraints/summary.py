"""A learnt model in words: :meth:`LearnedConstraints.summary` and ``torch-constraints inspect``.

Rank, options, eq. (10) per rank (eq. 10 per point, in units of mean ``||u||^2``: the unit of
:func:`~torch_constraints.evaluation.eq10_per_point`), what training chose (``train_info``,
present on a model just learnt, not saved), and the learnt rows at one state: for Algorithm 1
the dominant candidate row of each row of the selection ``Lambda`` (e.g. ``rows ≈ (v_x, v_z)``),
for Algorithm 2 the rows of ``A(x)``.
"""

from __future__ import annotations

import math
from typing import Any

import torch

__all__ = ["summary"]

_ROW_MODELS = ("constant", "mixed", "rbf")


def _g(v: float) -> str:
    return f"{v:.4g}" if math.isfinite(v) else "-"


def summary(model, x: Any = None, points: int | None = None) -> str:
    """``model`` (one problem) in a few lines; ``x (P,)``: the state for the rows (default: the
    mean of the constraint basis's centres, inside the training data); ``points``: the number
    of training points, to state eq. (10) per point (``model.config["points"]`` where saved)."""
    if model.batched:
        raise ValueError("summary() describes one problem: use model[b].summary()")
    cfg = model.config
    P, Q = cfg["state_dim"], cfg["action_dim"]
    lines = [
        f"LearnedConstraints: rank {model.rank} (Algorithm {model.algorithm}), P={P} state and Q={Q} "
        f"action columns, {cfg.get('dtype', model.dtype)}"
    ]
    keys = ("method", "ns_basis", "constraint_basis", "centres", "row_model", "objective", "solver", "seed")
    lines.append("options: " + ", ".join(f"{k}={cfg[k]}" for k in keys if k in cfg))
    if model.features is not None:
        lines.append(f"candidate rows: {model.features!r}")
    n = points if points is not None else cfg.get("points")
    e = model.eq10.tolist()
    unit = "per point, in units of mean ||u||^2" if n else "summed over the training points / mean ||u||^2"
    curve = "  ".join(f"{s}: {_g(v / n if n else v)}" for s, v in enumerate(e) if math.isfinite(v))
    lines.append(f"eq. (10) on the training data after 0, 1, ... rows ({unit}): {curve}")
    info = model.train_info
    if info is not None:
        chose = [f"method {info.method}"]
        if info.choice is not None:
            chose.append(f"row model {_ROW_MODELS[int(info.choice[0])]}")
        if info.closed_form is not None:
            chose.append(f"closed form {'yes' if bool(info.closed_form[0]) else 'no'}")
        if info.heldout is not None and bool(info.heldout[0]):
            chose.append("rows and rank by held-out eq. (10)")
        if info.ambiguous is not None:
            chose.append(f"rank ambiguous {'yes' if bool(info.ambiguous[0]) else 'no'}")
        kinds = ["constant" if int(k) == 0 else "state-dependent" for k in info.row_kind[0, : model.rank]]
        if kinds:
            chose.append("rows " + ", ".join(kinds))
        lines.append("training chose: " + "; ".join(chose))
    else:
        lines.append("training chose: unknown for a loaded model (train_info is not saved in model files)")
    if x is None:
        x = model.constraint_model.basis.centres[0].mean(0)
    x = torch.as_tensor(x, dtype=model.dtype, device=model.device).reshape(1, P)
    at = ", ".join(_g(float(v)) for v in x[0])
    if model.rank == 0:
        lines.append(f"rows at x = ({at}): none (no constraint)")
    elif model.algorithm == 1:
        lam = model.selection(x)[0]  # (S, R)
        names = getattr(model.features, "row_names", None) or [f"row {r}" for r in range(lam.shape[-1])]
        dom = [names[int(r.abs().argmax())] for r in lam]
        weights = "; ".join("[" + ", ".join(_g(float(v)) for v in r) + "]" for r in lam)
        lines.append(f"rows at x = ({at}): rows ≈ ({', '.join(dom)}); Lambda = {weights}")
    else:
        A = model.constraint(x)[0]  # (S, Q)
        rows = "; ".join("[" + ", ".join(_g(float(v)) for v in r) + "]" for r in A)
        lines.append(f"rows at x = ({at}): A = {rows}")
    return "\n".join(lines)
