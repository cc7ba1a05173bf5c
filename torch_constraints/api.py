"""The entry point :func:`learn_constraints`: checks the input, runs the
:class:`~torch_constraints.Trainer`, returns a :class:`~torch_constraints.LearnedConstraints`."""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from .checks import as_tensor, check_basis, check_finite, check_groups, wrap_features
from .choices import POLICY_MODELS, check_choice
from .fileformat import FORMAT_VERSION, load
from .model import LearnedConstraints
from .solvers import Solver
from .trainer import Trainer

__all__ = ["learn_constraints", "LearnedConstraints", "load", "FORMAT_VERSION"]


def learn_constraints(
    X: Any,
    U: Any,
    *,
    ns_basis: int | str = 16,
    constraint_basis: int | str = 16,
    centres: str = "auto",
    max_rank: int | None = None,
    null_space_component: Any = None,
    features: Callable | None = None,
    objective: str = "eq8",
    row_model: str = "auto",
    solver: str | Solver = "lm",
    groups: Any = None,
    seed: int = 0,
    dtype: torch.dtype = torch.float64,
    device: str | torch.device | None = None,
    log_dir: str | os.PathLike | None = None,
    run_name: str | None = None,
    progress: bool = False,
    policy: str | None = None,
    policy_basis: int = 16,
    state_dependent: bool = True,
    refine: str = "none",
    **trainer_options,
) -> LearnedConstraints:
    """Learn the task-space constraint ``A(x)`` from observations ``u = A^+ b + N pi``.

    Step 1 learns ``u~_ns = W^T beta(x)`` by eq. (6); step 2 learns rows of ``A~`` one at a
    time — unit vectors from spherical angles (eq. 13) modelled by RBFs, fitted by eq. (10)
    (or (8)) — Algorithm 2; or, with ``features`` ``Phi(x)`` of candidate rows, the selection
    ``Lam`` of ``A = Lam Phi`` by eq. (10) (or (12)) — Algorithm 1; step 3 keeps a row only while
    eq. (10) falls (§III-C).

    Args:
        X: states ``(N, P)``, or ``(B, N, P)`` for ``B`` independent problems.
        U: actions ``(N, Q)`` (or ``(B, N, Q)``).
        ns_basis: RBFs of ``u~_ns`` (paper: 16 for the toy), or ``"auto"`` (held-out eq. 6).
        constraint_basis: RBFs of the row angles; ``1`` gives state-independent rows.
        centres: ``"auto"`` (grid for ``P <= 2``, else k-means), ``"grid"`` (from edge to edge
            of the data's box), ``"cells"`` (a grid of cell midpoints) or ``"kmeans"``.
        max_rank: most rows (default ``Q``).
        null_space_component: a precomputed ``u~_ns`` ``(N, Q)``; step 1 is skipped.
        features: ``Phi``: a callable mapping ``X (N, P)`` to candidate rows ``(N, R, Q)``.
        objective: ``"eq8"`` (``"eq12"`` is the same with features; Alg. 1/2) or ``"eq10"`` for
            fitting rows; the rank is always chosen by eq. (10).
        row_model: ``"auto"`` (constant or state-dependent row per held-out eq. 10),
            ``"constant"`` or ``"rbf"``.
        solver: ``"lm"``, ``"lbfgs"`` or a :class:`~torch_constraints.solvers.Solver`.
        groups: optional ``(N,)`` integer labels of the points, e.g. the trajectory of each
            sample: model selection then holds out whole groups. Recommended for trajectory
            data (neighbouring samples of one trajectory look alike to a random split);
            without it, data in trajectory order get their rank flagged ambiguous with an
            :class:`~torch_constraints.AmbiguousRankWarning` that asks for ``groups``.
        seed: seeds every random choice; the same seed gives the same model.
        dtype, device: of the computation (inputs are converted).
        log_dir: write tensorboard logs to the run folder ``log_dir/run_name`` (see
            :mod:`torch_constraints.monitor` for the tags); ``model.run_dir`` names it.
        run_name: the run's folder name (default: time stamp, algorithm and batch size; a
            suffix keeps runs of the same name apart).
        progress: show tqdm progress bars (step 1, rank steps).
        policy: also learn the null-space policy ``π~`` (``"rbf"`` or ``"mlp"``, see
            :meth:`LearnedConstraints.fit_policy`) on the training states; ``None``: no.
        policy_basis: RBFs of an ``"rbf"`` policy.
        state_dependent: ``False`` learns a state-independent constraint (the same as
            ``constraint_basis=1``): Alg. 2 rows in closed form (eq. 10 is then a trace: the
            eigenvectors of ``sum u_ns u_ns^T - u_ts u_ts^T``), Alg. 1 a constant selection.
        refine: ``"none"`` (Algorithm 2 as written) or ``"eq10"``: problems whose learnt
            constraint is constant (Alg. 2, rank between 1 and ``Q - 1``) are then refitted by
            eq. (10) minimised jointly over ``u~_ns`` (same number of RBFs; width and placement
            by leave-one-out eq. 10) and ``A~``, in closed form, at the rank step 3 chose
            (design notes, "Joint refit (refine='eq10')"); ``model.train_info.refined`` says
            which problems were refitted. An option of ``method="paper"``.
        **trainer_options: further :class:`~torch_constraints.trainer.Trainer` options, among
            them ``method``: ``"joint"`` (default: the paper's steps, then constant constraints
            of any null-space dimension, ``u~_ns`` and the rank in closed form, a warning when
            the data do not decide the rank) or ``"paper"`` (the paper's steps as written).

    Returns:
        a :class:`LearnedConstraints`.

    Performance:
        one problem of a few hundred points is thousands of tiny tensor operations: on a
        machine with few cores ``torch.set_num_threads(1)`` makes it faster (design notes,
        "One torch thread for one small problem"). Independent problems batched as
        ``(B, N, P)`` are solved together; a large batch is split over torch's threads, each
        part one batched solve with one torch thread (``workers=`` option of the
        :class:`~torch_constraints.Trainer`; ``workers=1`` keeps one solve).

    Example:
        >>> import torch_constraints as tc
        >>> from torch_constraints.systems import toy
        >>> d = toy.generate("linear", 150, seed=1)[0]
        >>> model = tc.learn_constraints(d.X, d.U)
        >>> model.rank
        1
    """
    _check_keywords(trainer_options)
    if dtype not in (torch.float32, torch.float64):
        raise ValueError(f"dtype must be torch.float32 or torch.float64, got {dtype}")
    X = as_tensor("X", X, dtype, device)
    U = as_tensor("U", U, dtype, device)
    if X.ndim not in (2, 3):
        raise ValueError(f"X must have shape (N, P) or (B, N, P), got {tuple(X.shape)}")
    if U.ndim != X.ndim:
        raise ValueError(
            f"U must have the same number of dimensions as X ({X.ndim}), got shape {tuple(U.shape)}"
        )
    batched = X.ndim == 3
    if not batched:
        X, U = X[None], U[None]
    if U.shape[0] != X.shape[0]:
        raise ValueError(f"U has {U.shape[0]} problems but X has {X.shape[0]}")
    if U.shape[1] != X.shape[1]:
        hint = _transposed_hint(X, U)
        raise ValueError(f"U has {U.shape[1]} rows but X has {X.shape[1]}{hint}")
    if X.shape[1] < X.shape[2] and U.shape[1] < U.shape[2]:
        # fewer points than state and action columns: one row per point is meant
        raise ValueError(
            f"X and U have {X.shape[1]} row(s) of {X.shape[2]} and {U.shape[2]} columns: one row "
            "per point is expected (N, P) and (N, Q); if the points are the columns, pass X.T, U.T"
        )
    B, N, P = X.shape
    Q = U.shape[-1]
    if B == 0 or N == 0 or P == 0 or Q == 0:
        raise ValueError(f"X and U must be non-empty, got X {tuple(X.shape)} and U {tuple(U.shape)}")
    check_finite("X", X)
    check_finite("U", U)
    zero = U.abs().amax((-1, -2)) == 0
    if bool(zero.any()):
        raise ValueError(
            "U is all zero" + (f" for problem(s) {zero.nonzero().flatten().tolist()}" if batched else "")
        )
    if null_space_component is None and N < 2:
        raise ValueError(
            f"X has {N} point: step 1 needs at least 2 (one is held out to select the fit), "
            "or pass null_space_component="
        )
    check_basis("ns_basis", ns_basis, N)
    check_basis("constraint_basis", constraint_basis, N)
    if max_rank is not None and (
        isinstance(max_rank, bool) or not isinstance(max_rank, (int, np.integer)) or max_rank < 0
    ):
        raise ValueError(f"max_rank must be a non-negative int or None, got {max_rank!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise TypeError(f"seed must be an int, got {type(seed).__name__}")
    if not isinstance(state_dependent, bool):
        raise TypeError(f"state_dependent must be a bool, got {type(state_dependent).__name__}")
    if policy is not None:
        check_choice("policy", policy, POLICY_MODELS)
        check_basis("policy_basis", policy_basis, N)
    groups = check_groups(groups, X.shape[1])
    # the options, checked by the trainer before any data is touched
    trainer = Trainer(
        ns_basis=ns_basis,
        constraint_basis=1 if not state_dependent else constraint_basis,
        centres=centres,
        max_rank=max_rank,
        objective=objective,
        row_model=row_model,
        solver=solver,
        seed=int(seed),
        groups=groups,
        progress=progress,
        trace=log_dir is not None,
        refine=refine,
        **trainer_options,
    )
    U_ns = None
    if null_space_component is not None:
        U_ns = as_tensor("null_space_component", null_space_component, dtype, device)
        if not batched:
            U_ns = U_ns[None]
        if U_ns.shape != U.shape:
            raise ValueError(
                f"null_space_component must have the shape of U {tuple(U.shape)}, got {tuple(U_ns.shape)}"
            )
        check_finite("null_space_component", U_ns)
    phi = wrap_features(features, batched)
    if phi is not None:
        Phi = phi(X[:, :1])
        if Phi.shape[-1] != Q:
            raise ValueError(
                f"features must give candidate rows with Q={Q} columns, got {tuple(Phi.shape[2:])}"
            )

    writer = run_dir = live = None
    if log_dir is not None:
        from torch.utils.tensorboard import SummaryWriter

        from .monitor import LiveLog, new_run_dir

        run_dir = new_run_dir(log_dir, run_name, algorithm=1 if phi is not None else 2, batch=B)
        writer = SummaryWriter(log_dir=run_dir, flush_secs=5)
        live = LiveLog(writer, B)
    try:
        fit = trainer.fit(X, U, phi, U_ns, live=live)
    except BaseException:  # an interrupted or failed fit keeps what it logged
        if writer is not None:
            writer.close()
        raise
    info = fit.info
    config = {
        "ns_basis": info.ns_basis,
        "constraint_basis": info.constraint_basis,
        "centres": centres,
        "objective": objective,
        "row_model": row_model,
        "solver": solver if isinstance(solver, str) else type(solver).__name__,
        "refine": refine,
        "method": info.method,
        "seed": int(seed),
        "dtype": str(dtype).replace("torch.", ""),
        "state_dim": P,
        "action_dim": Q,
        "points": int(X.shape[1]),  # training points per problem: eq. (10) per point
    }
    model = LearnedConstraints(fit.ns, fit.constraint, batched, config, info.eq10, info.ns_cost, features)
    model.train_info = info
    if policy is not None:
        model.fit_policy(
            X if batched else X[0],
            fit.U_ns if batched else fit.U_ns[0],
            policy=policy,
            policy_basis=policy_basis,
            centres=centres,
            seed=int(seed),
        )
    if writer is not None:
        from .monitor import log_training

        try:
            log_training(writer, info, model, X, U, live=True)
        finally:
            writer.close()
        model.run_dir = run_dir
    return model


def _check_keywords(options: dict) -> None:
    """Keywords that neither :func:`learn_constraints` nor the :class:`Trainer` takes: a
    ``TypeError`` naming the nearest valid one (e.g. ``ns_bases`` -> ``ns_basis``)."""
    import difflib
    import inspect

    valid = set(inspect.signature(Trainer.__init__).parameters) - {"self"}
    unknown = [k for k in options if k not in valid]
    if not unknown:
        return
    names = valid | set(inspect.signature(learn_constraints).parameters) - {"trainer_options"}
    k = unknown[0]
    near = difflib.get_close_matches(k, sorted(names), n=1)
    hint = f": did you mean {near[0]!r}?" if near else " (see help(tc.learn_constraints) and tc.Trainer)"
    raise TypeError(f"learn_constraints() got an unexpected keyword argument {k!r}{hint}")


def _transposed_hint(X: torch.Tensor, U: torch.Tensor) -> str:
    """``"; X looks transposed …"`` when swapping X's (or U's) last two axes makes the point
    counts agree, else ``""``."""
    for name, A, B in (("U", U, X), ("X", X, U)):  # the wide one (fewer rows than columns) first
        if A.shape[1] < A.shape[2] and A.shape[2] == B.shape[1]:
            shape = tuple(A.shape[1:])
            return f" — {name} of shape {shape} looks transposed (one row per point): pass {name}.T"
    return ""
