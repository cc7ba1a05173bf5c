"""Tensorboard monitoring of training runs.

:func:`~torch_constraints.learn_constraints` with ``log_dir=`` writes one run folder per call
(``log_dir/run_name``, see :func:`new_run_dir`) so that runs sit side by side. The solver
histories are written while the fit runs, each as its solve ends (:class:`LiveLog`), the rest
when it has ended; an interrupted fit keeps what it wrote. Tags (for a batched call, the first
:data:`LOG_PROBLEMS` problems get a ``problem{b}/`` prefix):

* ``step1/eq6/restart0`` — eq. (6) per iteration of the final step-1 solve;
* ``rows/{model}/row{s}/{constant|rbf}/restart{c}`` — the row's objective (eq. 8, or eq. 12
  with features) per iteration and start, ``model`` the row model grown (constant, mixed,
  rbf); ``.../refine_eq10/...`` the refit of the last kept row by eq. (10);
* ``rank/eq10`` — eq. (10) after ``s`` rows at step ``s``, per point in units of mean ``||u||^2``
  (:func:`~torch_constraints.evaluation.eq10_per_point`, as ``fit`` and ``evaluate`` print it);
  ``rank/chosen`` the kept rank and ``rank/eq10_chosen`` eq. (10) there;
* ``refine/refitted`` — 1 where ``refine="eq10"`` refitted the problem, else 0 (only with
  ``refine="eq10"``; ``mean/refine/refitted`` the share over a batch);
* hparams (the configuration; metrics ``hparam/rank``, ``hparam/eq10`` and the evaluation
  metrics ``hparam/NPPE``, ``hparam/NPOE``, ``hparam/NNCE``, which
  ``evaluate(model, …, log_dir=True)`` fills in);
* figures: ``figures/rank_curve`` and, for 2-D states and actions, ``figures/field`` (the
  learnt ũ_ns field and constraint direction over the observations);
* :func:`~torch_constraints.evaluate` with ``log_dir=True`` adds ``eval/NPPE``, ``eval/NPOE``,
  ``eval/NNCE`` and ``figures/field_vs_truth``.
"""

from __future__ import annotations

import math
import os
import re
import threading
import time
from pathlib import Path

import torch

__all__ = ["new_run_dir", "log_training", "LiveLog", "rank_figure", "field_figure", "LOG_PROBLEMS"]

#: problems of a batched call that get their own scalars (the rest only enter the means)
LOG_PROBLEMS = 4


#: evaluation metrics declared as HParams metrics at training (``evaluate`` writes them)
EVAL_METRICS = ("NPPE", "NPOE", "NNCE")


def new_run_dir(log_dir, run_name: str | None, algorithm: int, batch: int) -> str:
    """``log_dir/run_name``, created; default name ``YYYYmmdd-HHMMSS-alg{1,2}[-B{batch}]``; an
    existing folder of that name gets a ``-2``, ``-3``… suffix instead of being mixed into (an
    atomic create: two runs started at once get two folders)."""
    if run_name is None:
        run_name = time.strftime("%Y%m%d-%H%M%S") + f"-alg{algorithm}" + (f"-B{batch}" if batch > 1 else "")
    elif not re.fullmatch(r"[\w.\-]+", run_name):
        raise ValueError(f"run_name must be a plain folder name (letters, digits, . _ -), got {run_name!r}")
    root = Path(log_dir)
    root.mkdir(parents=True, exist_ok=True)
    path, k = root / run_name, 2
    while True:
        try:
            path.mkdir()  # fails if another run took the name first
            return os.fspath(path)
        except FileExistsError:
            path, k = root / f"{run_name}-{k}", k + 1


def _scalars(writer, tag: str, values, start: int = 0) -> None:
    for i, v in enumerate(values):
        v = float(v)
        if math.isfinite(v):
            writer.add_scalar(tag, v, start + i)


def _prefix(b: int, B: int) -> str:
    return "" if B == 1 else f"problem{b}/"


class LiveLog:
    """The solver histories of a running fit, written to a tensorboard run as each solve ends
    and flushed, so that curves appear during training and an interrupted fit keeps them (a
    :class:`~torch_constraints.learn.record.LiveSink`; tags as in :func:`log_training`).

    Args:
        writer: the run's ``SummaryWriter``.
        n_problems: ``B`` of the whole batch (problem prefixes as in :func:`log_training`).
        index: for a part of a split batch, its problems' indices in the batch.
    """

    def __init__(self, writer, n_problems: int, index: torch.Tensor | None = None, lock=None):
        self.writer, self.n_problems, self.index = writer, n_problems, index
        self._lock = lock or threading.Lock()  # the parts of a split batch share the writer

    def part(self, idx: torch.Tensor) -> LiveLog:
        index = idx if self.index is None else self.index[idx.to(self.index.device)]
        return LiveLog(self.writer, self.n_problems, index.cpu(), self._lock)

    def __call__(self, tag: str, history: torch.Tensor) -> None:
        problems = range(history.shape[1]) if self.index is None else self.index.tolist()
        with self._lock:
            for b, g in enumerate(problems):
                if g < LOG_PROBLEMS:
                    for c in range(history.shape[2]):
                        _scalars(
                            self.writer, f"{_prefix(g, self.n_problems)}{tag}/restart{c}", history[:, b, c]
                        )
            self.writer.flush()


def log_training(writer, info, model, X: torch.Tensor, U: torch.Tensor, live: bool = False) -> None:
    """Write the tags listed in the module docstring for a finished training (``live``: the
    solver histories were written during training by a :class:`LiveLog`)."""
    B = model.batch_size
    prefixes = [_prefix(b, B) for b in range(min(B, LOG_PROBLEMS))]
    if not live:
        histories = LiveLog(writer, B)
        for tag, hist in info.log:  # (T, B, C)
            histories(tag, hist)
    ranks = model.ranks
    per_point = info.eq10 / X.shape[-2]  # eq10_per_point's unit, as fit and evaluate print
    for b, pre in enumerate(prefixes):
        _scalars(writer, f"{pre}rank/eq10", per_point[b])
        writer.add_scalar(f"{pre}rank/chosen", int(ranks[b]), 0)
        writer.add_scalar(f"{pre}rank/eq10_chosen", float(per_point[b, ranks[b]]), 0)
    if B > 1:
        writer.add_scalar("mean/rank/chosen", float(ranks.double().mean()), 0)
    if info.refined is not None:
        for b, pre in enumerate(prefixes):
            writer.add_scalar(f"{pre}refine/refitted", int(info.refined[b]), 0)
        if B > 1:
            writer.add_scalar("mean/refine/refitted", float(info.refined.double().mean()), 0)
    chosen = per_point.gather(1, ranks[:, None].to(per_point.device))[:, 0]
    hp = {k: v if isinstance(v, (int, float, str, bool)) else str(v) for k, v in model.config.items()}
    hp["algorithm"] = model.algorithm
    hp["batch"] = B
    metrics = {"hparam/rank": float(ranks.double().mean()), "hparam/eq10": float(chosen.mean())}
    # declared now, filled by evaluate(log_dir=True): the HParams table shows the latest value
    metrics.update({f"hparam/{k}": math.nan for k in EVAL_METRICS})
    writer.add_hparams(hp, metrics, run_name=".")
    writer.add_figure("figures/rank_curve", rank_figure(info.eq10[0], int(ranks[0])), 0)
    if X.shape[-1] == 2 and U.shape[-1] == 2:
        m0 = model if B == 1 else model[0]
        writer.add_figure("figures/field", field_figure(m0, X[0], U[0]), 0)
    writer.flush()


def _figure(size):
    """A matplotlib figure without pyplot: switching backends (``matplotlib.use``) inside a
    notebook would stop its inline plots."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=size)
    return fig, fig.add_subplot()


def rank_figure(eq10: torch.Tensor, rank: int):
    """Eq. (10) against the number of rows, the kept rank marked (§III-C)."""
    e = eq10.detach().double().cpu()
    s = torch.arange(len(e))
    ok = torch.isfinite(e)
    fig, ax = _figure((4, 3))
    ax.semilogy(s[ok], e[ok].clamp_min(1e-300), "o-", color="tab:blue")
    ax.semilogy(
        [rank], [max(float(e[rank]), 1e-300)], "s", ms=12, mfc="none", color="tab:red", label="kept rank"
    )
    ax.set_xlabel("rows s")
    ax.set_ylabel("eq. (10)")
    ax.set_xticks(s.tolist())
    ax.legend()
    fig.tight_layout()
    return fig


def _row_direction(v: torch.Tensor) -> torch.Tensor:
    return v / v.norm(dim=-1, keepdim=True).clamp_min(1e-300)


def field_figure(model, X, U, u_ns_true=None, N_true=None, max_points: int = 400):
    """2-D states and actions: observed ``u`` (grey), learnt ``ũ_ns`` (red; true in black when
    given) and the first constraint row of ``Ã`` as a short segment (learnt red, true black,
    the true one from the top eigenvector of ``I - N``)."""
    X = torch.as_tensor(X, dtype=model.dtype, device=model.device)[:max_points]
    U = torch.as_tensor(U, dtype=model.dtype)[:max_points].cpu()
    fig, ax = _figure((5, 5))
    x = X.cpu()
    kw = dict(angles="xy", scale_units="xy", width=0.003)
    span = float((x.max(0).values - x.min(0).values).max()) or 1.0
    sc = 0.05 * span / float(U.norm(dim=-1).max().clamp_min(1e-300))
    ax.quiver(x[:, 0], x[:, 1], sc * U[:, 0], sc * U[:, 1], color="0.7", label="u", **kw)
    if model.null_space_model is not None:
        uns = model.null_space_component(X).cpu()
        ax.quiver(
            x[:, 0], x[:, 1], sc * uns[:, 0], sc * uns[:, 1], color="tab:red", label="learnt ũ_ns", **kw
        )
    if u_ns_true is not None:
        t = torch.as_tensor(u_ns_true, dtype=U.dtype)[:max_points].cpu()
        ax.quiver(x[:, 0], x[:, 1], sc * t[:, 0], sc * t[:, 1], color="k", label="true u_ns", **kw)
    seg = 0.025 * span
    sub = slice(None, None, max(1, len(x) // 60))

    def segments(dirs, color, label):
        d = dirs[sub]
        p = x[sub]
        for i in range(len(p)):
            ax.plot(
                *[[p[i, j] - seg * d[i, j], p[i, j] + seg * d[i, j]] for j in range(2)],
                color=color,
                lw=2,
                label=label if i == 0 else None,
            )

    if model.rank > 0:
        segments(_row_direction(model.constraint(X)[:, 0].cpu()), "tab:red", "learnt row of Ã")
    if N_true is not None:
        Nt = torch.as_tensor(N_true, dtype=U.dtype)[:max_points].cpu()
        eye = torch.eye(2, dtype=U.dtype)
        vals, vecs = torch.linalg.eigh(eye - Nt)
        if bool((vals[:, -1] > 0.5).all()):
            segments(vecs[..., -1], "k", "true row of A")
    ax.set_aspect("equal")
    ax.set_xlabel("x₁")
    ax.set_ylabel("x₂")
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    return fig
