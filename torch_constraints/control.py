"""Operational-space control under true or learnt constraints, and batched rollouts.

Once a constraint ``A(x)`` (the task space) has been learnt, *new* task policies can be run
in it (the paper's §II and §IV-B, Fig. 5). This module builds such controllers as velocity
fields ``x (M, P) -> u (M, Q)`` and integrates them:

* :func:`operational_space_action` — eq. (2), ``u = A^+ b + N pi`` with eq. (3)
  ``N = I - A^+ A``.
* :func:`selection_policy` — **form (a)**, for a selection ``Lam`` of candidate rows
  ``Phi = J`` (Algorithm 1, or the true selection): ``A~ = Lam J``, and the new task policy
  is expressed in the selected coordinates, ``b' = Lam K (r' - r)``; then
  ``u = A~^+ b' + N~ pi``.
* :func:`projected_policy` — **form (b)**, for any learnt projection ``N~`` (Algorithm 2 or
  1): a controller that does not know which coordinates form the task acts through the
  *full* task Jacobian, ``u' = J^+ K (r' - r)``, and the learnt projection keeps only its
  task-relevant part, ``u = (I - N~) u' + N~ pi``.
* :func:`rollout` — explicit Euler ``x <- x + dt u(x)``, all trajectories advanced together.

Nothing here is specific to a robot: the task is given by ``task_fn``, a callable
``x (M, P) -> (r (M, R), J (M, R, Q))`` of task coordinates and their Jacobian (e.g.
``PlanarArm.task`` with ``R = 3`` rows ``x, z, psi``; for a hand, the 3x4 thumb-tip position
Jacobian). Rollouts need ``P == Q`` (state ``x = q``, action ``u = qdot``).

Why form (b) is right for the true ``N``: with ``A = Lam J`` and ``J J^+ = I`` (``J`` of full
row rank: invertible for the arm, ``R = Q = 3``), ``(I - N) J^+ = A^+ A J^+ = A^+ Lam J J^+ =
A^+ Lam``, so form (b) equals
``A^+ Lam K (r' - r) + N pi`` — eq. (2) with ``b' = Lam K (r' - r)``, i.e. form (a). The same
algebra holds for a learnt ``A~ = Lam~ J`` (Algorithm 1), so for such models the two forms
give the same ``u``; they may differ where ``J`` loses row rank (singular configurations,
``R > Q``, or the AR10 hand, whose 3x4 thumb-tip Jacobian has rank 2 everywhere: form (b)
still equals the ground truth there, tested in ``tests/test_ar10_system.py``), and for
Algorithm 2 models only form (b) applies.

Targets: ``target`` is ``(R,)`` or ``(M, R)`` (one row per trajectory); a ``NaN`` entry marks a
coordinate that is not controlled (its error is taken as 0), e.g. ``(-1, 2, nan)`` for an
``(x, z)`` task of the arm. The error ``r' - r`` is not wrapped: angles are used as
``task_fn`` returns them (the arm's ``psi`` is unwrapped).

Pseudo-inverses use :func:`torch.linalg.pinv` (an SVD): it is batched, works on CPU and CUDA
alike (``torch.linalg.lstsq`` takes ``rcond`` only with the CPU drivers ``gelsd``/``gelss``;
CUDA has only ``gels``, which assumes full rank), and it is well defined at rank-deficient
``A`` — singular values below ``rtol * sigma_max`` are dropped. The default ``rtol=None`` is
PyTorch's (``eps * max(S, Q)``), the same pinv that
:class:`~torch_constraints.systems.planar_arm.PlanarArm` uses to generate data, so a true
rollout here reproduces its trajectories; pass a larger ``rtol`` (e.g. ``1e-6``) to damp the
large joint velocities near kinematic singularities.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch
from torch import Tensor

from .objectives import null_space_projector

__all__ = [
    "VelocityField",
    "as_projection_fn",
    "as_selection_fn",
    "null_space_projector",
    "operational_space_action",
    "projected_policy",
    "rollout",
    "selection_policy",
    "task_error",
]

TaskFn = Callable[[Tensor], tuple[Tensor, Tensor]]
StateFn = Callable[[Tensor], Tensor]


# ---------------------------------------------------------------------------- linear algebra
def _check_float(name: str, T: Any) -> Tensor:
    if not isinstance(T, Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(T).__name__}")
    if not (T.is_floating_point()):
        raise TypeError(f"{name} must be a real floating-point tensor, got dtype {T.dtype}")
    return T


def _pinv(A: Tensor, rtol: float | None) -> Tensor:
    return torch.linalg.pinv(A) if rtol is None else torch.linalg.pinv(A, rtol=rtol)


def operational_space_action(
    A: Tensor,
    b: Tensor,
    N: Tensor | None = None,
    pi: Tensor | None = None,
    *,
    rtol: float | None = None,
) -> Tensor:
    """Eq. (2): ``u = A^+ b + N pi`` (batched).

    Args:
        A: ``(..., S, Q)`` constraint matrices.
        b: ``(..., S)`` task-space policy.
        N: ``(..., Q, Q)`` projection; default eq. (3) ``I - A^+ A`` of ``A``.
        pi: ``(..., Q)`` null-space policy; default 0.
        rtol: relative singular-value cut-off of ``A^+`` (default: PyTorch's, see the module
            docstring); robust at rank-deficient ``A``.

    Leading (batch) dimensions broadcast, e.g. ``A (M, S, Q)`` with ``b (M, S)``.

    Returns:
        ``u (..., Q)``. For full-row-rank ``A`` it satisfies ``A u = b`` (eq. 1) and
        ``N u = N pi``.

    Raises:
        ValueError: shapes that do not fit together.
    """
    A, b = _check_float("A", A), _check_float("b", b)
    if A.ndim < 2:
        raise ValueError(f"A must have shape (..., S, Q), got {tuple(A.shape)}")
    S, Q = A.shape[-2:]
    if b.ndim < 1 or b.shape[-1] != S:
        raise ValueError(f"b must have shape (..., S={S}) to match A {tuple(A.shape)}, got {tuple(b.shape)}")
    batch = [A.shape[:-2], b.shape[:-1]]
    if N is not None:
        N = _check_float("N", N)
        if N.ndim < 2 or N.shape[-2:] != (Q, Q):
            raise ValueError(f"N must have shape (..., {Q}, {Q}) to match A, got {tuple(N.shape)}")
        batch.append(N.shape[:-2])
    if pi is not None:
        pi = _check_float("pi", pi)
        if pi.ndim < 1 or pi.shape[-1] != Q:
            raise ValueError(f"pi must have shape (..., Q={Q}) to match A, got {tuple(pi.shape)}")
        batch.append(pi.shape[:-1])
    try:
        torch.broadcast_shapes(*batch)
    except RuntimeError:
        shapes = [tuple(s) for s in batch]
        raise ValueError(f"batch dimensions of A, b, N, pi do not broadcast: {shapes}") from None
    A_pinv = _pinv(A, rtol)
    u = (A_pinv @ b.unsqueeze(-1)).squeeze(-1)
    if pi is not None:
        if N is None:
            N = torch.eye(Q, dtype=A.dtype, device=A.device) - A_pinv @ A
        u = u + (N @ pi.unsqueeze(-1)).squeeze(-1)
    return u


# ---------------------------------------------------------------------------- task policy
def task_error(r: Tensor, target: Tensor) -> Tensor:
    """``r' - r`` ``(M, R)``, with 0 where ``target`` is ``NaN`` (coordinate not controlled).

    ``r (M, R)``; ``target (R,)`` or ``(M, R)``.
    """
    target = target.to(dtype=r.dtype, device=r.device)
    if target.shape not in ((r.shape[-1],), tuple(r.shape)):
        raise ValueError(
            f"target must have shape ({r.shape[-1]},) or {tuple(r.shape)}, got {tuple(target.shape)}"
        )
    e = target - r
    return torch.where(torch.isnan(e), torch.zeros_like(e), e)


def _gain_matrix(gain: Any, R: int) -> Tensor:
    """``K`` as a ``(R, R)`` float64 tensor from a scalar, ``(R,)`` diagonal or ``(R, R)``."""
    K = torch.as_tensor(gain, dtype=torch.float64)
    if K.ndim == 0:
        return K * torch.eye(R, dtype=torch.float64)
    if K.shape == (R,):
        return torch.diag(K)
    if K.shape == (R, R):
        return K
    raise ValueError(f"gain must be a scalar, ({R},) or ({R}, {R}), got shape {tuple(K.shape)}")


def _target(target: Any) -> tuple[Tensor, int]:
    t = torch.as_tensor(target)
    if not t.is_floating_point():
        t = t.to(torch.float64)
    if t.ndim not in (1, 2) or t.shape[-1] == 0:
        raise ValueError(f"target must have shape (R,) or (M, R), got {tuple(t.shape)}")
    return t, int(t.shape[-1])


def _task(task_fn: TaskFn, x: Tensor, R: int) -> tuple[Tensor, Tensor]:
    out = task_fn(x)
    if not (isinstance(out, tuple) and len(out) == 2):
        raise ValueError("task_fn must return a pair (r (M, R), J (M, R, Q))")
    r, J = out
    M = x.shape[0]
    if r.shape != (M, R) or J.ndim != 3 or J.shape[:2] != (M, R):
        raise ValueError(
            f"task_fn must return r ({M}, {R}) and J ({M}, {R}, Q) for target of length {R}; "
            f"got r {tuple(r.shape)} and J {tuple(J.shape)}"
        )
    return r.to(x.dtype), J.to(x.dtype)


def _null_policy(null_policy: StateFn | None, x: Tensor, Q: int) -> Tensor:
    if null_policy is None:
        return x.new_zeros(x.shape[0], Q)
    pi = null_policy(x)
    if not isinstance(pi, Tensor) or pi.shape != (x.shape[0], Q):
        shape = tuple(pi.shape) if isinstance(pi, Tensor) else type(pi).__name__
        raise ValueError(f"null_policy must map x (M, P) to pi ({x.shape[0]}, {Q}), got {shape}")
    return pi.to(x.dtype)


def _as_states(x: Any) -> Tensor:
    x = torch.as_tensor(x)
    if not x.is_floating_point():
        x = x.to(torch.float64)
    if x.ndim != 2:
        raise ValueError(f"x must have shape (M, P), got {tuple(x.shape)}")
    return x


# ---------------------------------------------------------------------------- model adapters
def _check_single(model: Any, what: str) -> None:
    if getattr(model, "batched", False):
        raise ValueError(f"{what}: a batched LearnedConstraints holds B problems; pass one, model[b]")


def as_projection_fn(model: Any, state_map: StateFn | None = None) -> StateFn:
    """``x (M, P) -> N~ (M, Q, Q)`` from a learnt model or a callable.

    Args:
        model: a single-problem :class:`~torch_constraints.LearnedConstraints` (its
            ``.projection``, eq. 3), any object with a ``.projection(X)`` method, or a callable
            ``x -> N (M, Q, Q)`` (returned as is, e.g. the true projection).
        state_map: ``x -> X`` the model's input ``(M, P')``; default identity (``x = q``).
    """
    if hasattr(model, "projection") and callable(model.projection):
        _check_single(model, "as_projection_fn")

        def fn(x: Tensor) -> Tensor:
            X = x if state_map is None else state_map(x)
            return model.projection(X).to(dtype=x.dtype, device=x.device)

        return fn
    if callable(model):
        return model if state_map is None else (lambda x: model(state_map(x)))
    raise TypeError(f"expected a LearnedConstraints or a callable x -> N, got {type(model).__name__}")


def as_selection_fn(model: Any, state_map: StateFn | None = None) -> StateFn:
    """``x (M, P) -> Lam (M, S, R)`` from an Algorithm 1 model, a callable or a constant.

    Args:
        model: a single-problem :class:`~torch_constraints.LearnedConstraints` learnt with
            ``features`` (its ``.selection``), a callable ``x -> Lam (M, S, R)``, or a
            constant ``(S, R)`` tensor (e.g. the true selection rows, two rows of ``I_3``).
        state_map: ``x -> X`` the model's input; default identity (``x = q``).
    """
    if isinstance(model, Tensor):
        if model.ndim != 2:
            raise ValueError(f"a constant selection must have shape (S, R), got {tuple(model.shape)}")
        Lam = model

        def const(x: Tensor) -> Tensor:
            L = Lam.to(dtype=x.dtype, device=x.device)
            return L.expand(x.shape[0], *L.shape)

        return const
    if hasattr(model, "selection") and callable(model.selection):
        _check_single(model, "as_selection_fn")

        def fn(x: Tensor) -> Tensor:
            X = x if state_map is None else state_map(x)
            try:
                L = model.selection(X)
            except AttributeError as e:  # an Algorithm 2 model has no selection
                raise TypeError(
                    f"form (a) needs a selection Lam (an Algorithm 1 model, learnt with features): {e}; "
                    "use projected_policy (form b) for Algorithm 2 models"
                ) from None
            return L.to(dtype=x.dtype, device=x.device)

        return fn
    if callable(model):
        return model if state_map is None else (lambda x: model(state_map(x)))
    raise TypeError(
        f"expected a LearnedConstraints, a callable x -> Lam or a tensor, got {type(model).__name__}"
    )


# ---------------------------------------------------------------------------- policies
class VelocityField:
    """A controller ``x (M, P) -> u (M, Q)``; :meth:`terms` also returns its parts.

    Made by :func:`selection_policy` (form a) or :func:`projected_policy` (form b).
    """

    def __init__(self, terms: Callable[[Tensor], dict[str, Tensor]], form: str):
        self._terms, self.form = terms, form

    def terms(self, x: Any) -> dict[str, Tensor]:
        """Dict with ``u (M, Q)``, ``u_ts (M, Q)`` (task part), ``u_ns (M, Q)`` (``N~ pi``),
        ``N (M, Q, Q)``, ``pi (M, Q)``, ``r (M, R)``, ``J (M, R, Q)``, ``e (M, R)``
        (``r' - r``), and ``A (M, S, Q)``, ``Lam (M, S, R)``, ``b (M, S)`` (form a) or
        ``u_prime (M, Q)`` (``J^+ K e``, form b)."""
        return self._terms(_as_states(x))

    def __call__(self, x: Any) -> Tensor:
        return self.terms(x)["u"]

    def __repr__(self) -> str:
        return f"VelocityField(form={self.form!r})"


def _task_setup(task_fn: TaskFn, target: Any, gain: Any) -> tuple[Tensor, int, Tensor]:
    """Checked ``target`` ``(R,)`` or ``(M, R)``, its ``R`` and the gain matrix ``K (R, R)``."""
    target, R = _target(target)
    K = _gain_matrix(gain, R)
    _check_callable(task_fn, "task_fn")
    return target, R, K


def selection_policy(
    selection: Any,
    task_fn: TaskFn,
    target: Any,
    gain: Any = 1.0,
    null_policy: StateFn | None = None,
    *,
    state_map: StateFn | None = None,
    rtol: float | None = None,
) -> VelocityField:
    """Form (a): ``u = A~^+ b' + N~ pi`` with ``A~ = Lam J`` and ``b' = Lam K (r' - r)``.

    For Algorithm 1 models, whose ``A~ = Lam Phi`` lives in task coordinates (``Phi = J``,
    eq. 11/17): the new task policy ``K (r' - r)`` is expressed in the learnt selected
    coordinates by ``Lam``; eq. (2) then maps it to joint space and eq. (3)
    ``N~ = I - A~^+ A~`` passes ``pi``. With the true (constant) selection rows this is the
    true controller ``A^+ b' + N pi`` of the paper's Fig. 5.

    Args:
        selection: ``Lam``: an Algorithm 1 :class:`~torch_constraints.LearnedConstraints`
            (single problem, learnt with ``features`` = the rows of ``task_fn``'s ``J``, in the
            same order), a callable ``x -> (M, S, R)`` or a constant ``(S, R)`` tensor.
        task_fn: ``x (M, P) -> (r (M, R), J (M, R, Q))``.
        target: ``r'`` ``(R,)`` or ``(M, R)``; ``NaN`` = not controlled (error 0).
        gain: ``K``: scalar, ``(R,)`` (diagonal) or ``(R, R)``.
        null_policy: ``x -> pi (M, Q)``; default 0.
        state_map: model input from ``x`` (default identity, ``x = q``).
        rtol: pinv cut-off (see :func:`operational_space_action`).

    Returns:
        a :class:`VelocityField` ``x (M, P) -> u (M, Q)``.
    """
    Lam_fn = as_selection_fn(selection, state_map)
    target, R, K = _task_setup(task_fn, target, gain)

    def terms(x: Tensor) -> dict[str, Tensor]:
        r, J = _task(task_fn, x, R)
        Q = J.shape[-1]
        Lam = Lam_fn(x)
        if Lam.ndim != 3 or Lam.shape[0] != x.shape[0] or Lam.shape[-1] != R:
            raise ValueError(f"selection must give Lam ({x.shape[0]}, S, {R}), got {tuple(Lam.shape)}")
        e = task_error(r, target)
        A = Lam @ J  # (M, S, Q)
        b = (Lam @ (e @ K.to(e).T).unsqueeze(-1)).squeeze(-1)  # (M, S)
        A_pinv = _pinv(A, rtol)
        N = torch.eye(Q, dtype=x.dtype, device=x.device) - A_pinv @ A
        pi = _null_policy(null_policy, x, Q)
        u_ts = (A_pinv @ b.unsqueeze(-1)).squeeze(-1)
        u_ns = (N @ pi.unsqueeze(-1)).squeeze(-1)
        return {
            "u": u_ts + u_ns, "u_ts": u_ts, "u_ns": u_ns, "A": A, "N": N, "Lam": Lam, "b": b,
            "pi": pi, "r": r, "J": J, "e": e,
        }  # fmt: skip

    return VelocityField(terms, "a")


def projected_policy(
    projection: Any,
    task_fn: TaskFn,
    target: Any,
    gain: Any = 1.0,
    null_policy: StateFn | None = None,
    *,
    state_map: StateFn | None = None,
    rtol: float | None = None,
) -> VelocityField:
    """Form (b): ``u = (I - N~) u' + N~ pi`` with ``u' = J^+ K (r' - r)``.

    For any model (Algorithm 2 or 1): ``u'`` comes from the *full* task Jacobian ``J`` — a
    controller that does not know which coordinates form the task — and the learnt
    projection keeps only its task-relevant part ``(I - N~) u'``; ``N~ pi`` is eq. (2)'s
    null-space term. For ``N`` of ``A = Lam J`` (true or Algorithm 1) with ``J`` of full row
    rank this equals form (a) (see the module docstring).

    Args:
        projection: ``N~``: a single-problem :class:`~torch_constraints.LearnedConstraints`
            (``.projection``, eq. 3) or a callable ``x -> (M, Q, Q)``.
        task_fn: ``x (M, P) -> (r (M, R), J (M, R, Q))``.
        target: ``r'`` ``(R,)`` or ``(M, R)``; ``NaN`` = not controlled (error 0).
        gain: ``K``: scalar, ``(R,)`` (diagonal) or ``(R, R)``.
        null_policy: ``x -> pi (M, Q)``; default 0.
        state_map: model input from ``x`` (default identity, ``x = q``).
        rtol: cut-off of ``J^+`` (see :func:`operational_space_action`).

    Returns:
        a :class:`VelocityField` ``x (M, P) -> u (M, Q)``.
    """
    N_fn = as_projection_fn(projection, state_map)
    target, R, K = _task_setup(task_fn, target, gain)

    def terms(x: Tensor) -> dict[str, Tensor]:
        r, J = _task(task_fn, x, R)
        Q = J.shape[-1]
        N = N_fn(x)
        if N.shape != (x.shape[0], Q, Q):
            raise ValueError(f"projection must give N ({x.shape[0]}, {Q}, {Q}), got {tuple(N.shape)}")
        e = task_error(r, target)
        u_prime = (_pinv(J, rtol) @ (e @ K.to(e).T).unsqueeze(-1)).squeeze(-1)
        pi = _null_policy(null_policy, x, Q)
        u_ns = (N @ pi.unsqueeze(-1)).squeeze(-1)
        u_ts = u_prime - (N @ u_prime.unsqueeze(-1)).squeeze(-1)
        return {
            "u": u_ts + u_ns, "u_ts": u_ts, "u_ns": u_ns, "N": N, "u_prime": u_prime, "pi": pi,
            "r": r, "J": J, "e": e,
        }  # fmt: skip

    return VelocityField(terms, "b")


def _check_callable(fn: Any, name: str) -> None:
    if not callable(fn):
        raise TypeError(f"{name} must be callable, got {type(fn).__name__}")


# ---------------------------------------------------------------------------- simulation
def rollout(x0: Any, velocity_fn: Callable[[Tensor], Tensor], n_steps: int, dt: float) -> Tensor:
    """Explicit Euler ``x_{t+1} = x_t + dt u(x_t)`` of ``T`` trajectories at once.

    Args:
        x0: ``(T, D)`` start states (or ``(D,)``, one trajectory); ints become float64.
        velocity_fn: ``x (T, D) -> u (T, D)``, evaluated once per step on all trajectories
            (e.g. a :class:`VelocityField`, or ``lambda q: arm.policy(q, r, sel)["u"]``).
        n_steps: number of steps (>= 1).
        dt: time step (> 0).

    Returns:
        ``(T, n_steps + 1, D)`` states, ``[:, 0]`` = ``x0``.

    Raises:
        ValueError: bad shapes, ``n_steps < 1``, ``dt <= 0``, or ``u`` of the wrong shape.
    """
    x = torch.as_tensor(x0)
    if not x.is_floating_point():
        x = x.to(torch.float64)
    if x.ndim == 1:
        x = x[None]
    if x.ndim != 2 or x.shape[0] == 0 or x.shape[1] == 0:
        raise ValueError(f"x0 must have shape (T, D) or (D,), got {tuple(torch.as_tensor(x0).shape)}")
    if isinstance(n_steps, bool) or not isinstance(n_steps, int) or n_steps < 1:
        raise ValueError(f"n_steps must be an int >= 1, got {n_steps!r}")
    if not float(dt) > 0:
        raise ValueError(f"dt must be > 0, got {dt!r}")
    _check_callable(velocity_fn, "velocity_fn")
    xs = [x]
    for _ in range(n_steps):
        u = velocity_fn(x)
        if not isinstance(u, Tensor) or u.shape != x.shape:
            shape = tuple(u.shape) if isinstance(u, Tensor) else type(u).__name__
            raise ValueError(f"velocity_fn must return u of shape {tuple(x.shape)} (as x), got {shape}")
        x = x + dt * u.to(x.dtype)
        xs.append(x)
    return torch.stack(xs, dim=1)
