"""The public model :class:`LearnedConstraints`: what :func:`~torch_constraints.learn_constraints`
returns and :func:`~torch_constraints.load` reads back."""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from torch import Tensor

from .checks import as_tensor, check_basis, check_finite
from .models import ConstraintModel, NullSpaceComponent
from .policy import MLPPolicy, RBFPolicy, fit_policy

__all__ = ["LearnedConstraints"]


class LearnedConstraints:
    """A learnt task-space constraint: ``u_ns`` (step 1), the rows of ``A`` and the projection.

    For one problem (2-D input) predictions take ``X (N, P)`` and return ``(N, ...)``; for a
    batch of ``B`` independent problems (3-D input) they take ``X (B, N, P)`` and return
    ``(B, N, ...)``, rows zero-padded to the largest rank. ``model[b]`` is problem ``b`` alone.

    Args:
        ns: the step-1 model (``None`` when ``u_ns`` was given to training).
        cm: the constraint rows.
        batched: whether predictions take ``(B, N, P)`` (else one problem, ``(N, P)``).
        config: JSON-able description of the options and sizes.
        eq10: ``(B, S_max + 1)`` eq. (10) on the training data per rank.
        ns_cost: ``(B,)`` the final eq. (6).
        features: the user's candidate rows ``X (N, P) -> (N, R, Q)`` (Alg. 1), else ``None``.
        policy: a learnt null-space policy, or ``None``.

    Attributes:
        rank: the learnt rank ``S`` (one problem).
        ranks: ``(B,)`` ranks.
        eq10: eq. (10) on the training data after ``0, 1, ...`` rows, ``(S_max + 1,)`` or
            ``(B, S_max + 1)``, summed over the training points in units of their mean
            ``||u||^2`` (``nan`` past the last row tried); divided by the number of points it is
            :func:`~torch_constraints.evaluation.eq10_per_point`, the unit that ``evaluate``,
            the command line and tensorboard report.
        run_dir: the tensorboard run folder of training (``log_dir=``), else ``None``.
        train_info: what training did (a :class:`~torch_constraints.learn.record.TrainInfo`:
            row model and ridge per problem, ...), set by
            :func:`~torch_constraints.learn_constraints`; not saved by :meth:`save`.
    """

    def __init__(
        self,
        ns: NullSpaceComponent | None,
        cm: ConstraintModel,
        batched: bool,
        config: dict,
        eq10: Tensor,
        ns_cost: Tensor,
        features: Callable | None = None,
        policy: RBFPolicy | MLPPolicy | None = None,
    ):
        self._ns, self._cm, self.batched, self.config = ns, cm, batched, config
        self._eq10, self._ns_cost, self._user_features = eq10, ns_cost, features
        self._policy = policy
        self.run_dir: str | None = None
        self.train_info = None

    # -- the parts
    @property
    def null_space_model(self) -> NullSpaceComponent | None:
        """The step-1 model ``u~_ns = W^T beta`` (batched module), ``None`` if ``u_ns`` was
        given to training."""
        return self._ns

    @property
    def constraint_model(self) -> ConstraintModel:
        """The constraint rows (batched module)."""
        return self._cm

    @property
    def policy_model(self) -> RBFPolicy | MLPPolicy | None:
        """The learnt null-space policy (batched module), ``None`` if none was learnt."""
        return self._policy

    @property
    def features(self) -> Callable | None:
        """The candidate rows ``X (N, P) -> (N, R, Q)`` of an Alg. 1 model, else ``None``."""
        return self._user_features

    @property
    def ns_cost(self) -> Tensor:
        """The final eq. (6) on the training data, ``()`` (or ``(B,)``; normalised units)."""
        return self._ns_cost if self.batched else self._ns_cost[0]

    # -- shapes and ranks
    @property
    def batch_size(self) -> int:
        return int(self._cm.active.shape[0])

    @property
    def ranks(self) -> Tensor:
        return self._cm.ranks.clone()

    @property
    def rank(self) -> int:
        if self.batched:
            raise AttributeError("a batched model has one rank per problem: use .ranks")
        return int(self._cm.ranks[0])

    @property
    def eq10(self) -> Tensor:
        return self._eq10 if self.batched else self._eq10[0]

    @property
    def algorithm(self) -> int:
        """``1`` for a model learnt with candidate rows ``features`` (Alg. 1), else ``2``."""
        return 1 if self._cm.features is not None else 2

    @property
    def state_dim(self) -> int:
        return int(self._cm.basis.centres.shape[-1])

    @property
    def dtype(self) -> torch.dtype:
        return self._cm.basis.centres.dtype

    @property
    def device(self) -> torch.device:
        return self._cm.basis.centres.device

    def __len__(self) -> int:
        return self.batch_size

    def __repr__(self) -> str:
        r = self.ranks.tolist()
        head = f"rank={r[0]}" if not self.batched else f"batch={self.batch_size}, ranks={r}"
        return f"LearnedConstraints({head}, algorithm={self.algorithm})"

    # -- predictions
    def batch_states(self, X: Any) -> Tensor:
        """``X`` checked (shape, columns, finite values) and converted to the model's dtype
        and device, as ``(B, N, P)`` (a leading ``1`` for a single-problem model)."""
        X = as_tensor("X", X, self.dtype, self.device)
        want = 3 if self.batched else 2
        if X.ndim != want:
            shape = "(B, N, P)" if self.batched else "(N, P)"
            raise ValueError(f"X must have shape {shape}, got {tuple(X.shape)}")
        P = self.state_dim
        if X.shape[-1] != P:
            raise ValueError(f"X has {X.shape[-1]} columns but the model was trained on P={P}")
        if self.batched and X.shape[0] != self.batch_size:
            raise ValueError(f"X has {X.shape[0]} problems but the model has B={self.batch_size}")
        check_finite("X", X)
        return X if self.batched else X[None]

    def _out(self, T: Tensor) -> Tensor:
        return T if self.batched else T[0]

    @torch.no_grad()
    def constraint(self, X: Any) -> Tensor:
        """``A~(x)``: ``(N, S, Q)`` (or ``(B, N, S_max, Q)``) — the rows (Alg. 2) or
        ``Lam Phi`` (Alg. 1)."""
        A = self._cm.constraint(self.batch_states(X))
        return self._out(A if self.batched else A[:, :, : self.rank])

    @torch.no_grad()
    def selection(self, X: Any) -> Tensor:
        """``Lam(x)`` ``(N, S, R)`` of an Alg. 1 model (candidate-row weights)."""
        if self._cm.features is None:
            raise AttributeError("selection() is defined for models learnt with features (Alg. 1)")
        L = self._cm.selection(self.batch_states(X))
        return self._out(L if self.batched else L[:, :, : self.rank])

    @torch.no_grad()
    def projection(self, X: Any) -> Tensor:
        """Eq. (3): ``N~(x) = I - A~^+ A~``, ``(N, Q, Q)`` (or ``(B, N, Q, Q)``)."""
        return self._out(self._cm.projection(self.batch_states(X)))

    @torch.no_grad()
    def null_space_component(self, X: Any) -> Tensor:
        """``u~_ns(x) = W^T beta(x)`` (step 1, eq. 6), ``(N, Q)`` (or ``(B, N, Q)``)."""
        if self._ns is None:
            raise RuntimeError(
                "this model was given a precomputed null_space_component: it has no u_ns model"
            )
        return self._out(self._ns(self.batch_states(X)))

    # -- the null-space policy (constraint-consistent learning)
    def fit_policy(
        self,
        X: Any,
        u_ns: Any = None,
        *,
        policy: str = "rbf",
        policy_basis: int = 16,
        centres: str = "auto",
        ridge: float | None = None,
        hidden: int = 32,
        seed: int = 0,
    ) -> LearnedConstraints:
        """Learn ``π~(x)`` from the states ``X`` by ``min sum_n ||u~_ns,n - N~_n π~(x_n)||^2`` +
        ridge (see :mod:`torch_constraints.policy`), with ``N~`` this model's projection and
        ``u~_ns`` its step-1 estimate (or ``u_ns`` given). ``policy``: ``"rbf"`` (a linear
        solve) or ``"mlp"`` (LBFGS). The model keeps the policy; returns ``self``; then
        :meth:`policy` predicts."""
        Xt = self.batch_states(X)
        if u_ns is None:
            if self._ns is None:
                raise ValueError("this model has no u_ns model: pass u_ns= to fit_policy")
            with torch.no_grad():
                Uns = self._ns(Xt)
        else:
            Uns = as_tensor("u_ns", u_ns, self.dtype, self.device)
            Uns = Uns if self.batched else Uns[None]
            if Uns.shape[:2] != Xt.shape[:2] or Uns.shape[-1] != self.config["action_dim"]:
                raise ValueError(f"u_ns must have shape (..., {Xt.shape[1]}, Q), got {tuple(Uns.shape)}")
            check_finite("u_ns", Uns)
        check_basis("policy_basis", policy_basis, Xt.shape[1])
        with torch.no_grad():
            Nproj = self._cm.projection(Xt)
        self._policy = fit_policy(
            Xt, Uns, Nproj, policy, int(policy_basis), centres, ridge, hidden, seed=int(seed)
        )
        self.config["policy"] = policy
        return self

    @torch.no_grad()
    def policy(self, X: Any) -> Tensor:
        """The learnt null-space policy ``π~(x)``, ``(N, Q)`` (or ``(B, N, Q)``)."""
        if self._policy is None:
            raise RuntimeError("no policy learnt: call fit_policy() or learn_constraints(policy=...)")
        return self._out(self._policy(self.batch_states(X)))

    # -- indexing
    def __getitem__(self, b: int) -> LearnedConstraints:
        if not isinstance(b, (int, np.integer)):
            raise TypeError(f"index must be an int, got {type(b).__name__}")
        if not -self.batch_size <= b < self.batch_size:
            raise IndexError(f"problem {b} out of range for B={self.batch_size}")
        b = int(b) % self.batch_size
        sl = slice(b, b + 1)
        out = LearnedConstraints(
            None if self._ns is None else self._ns.select(sl),
            self._cm.select(sl, max_rank=int(self._cm.ranks[b])),
            False,
            dict(self.config),
            self._eq10[sl].clone(),
            self._ns_cost[sl].clone(),
            self._user_features,
            None if self._policy is None else self._policy.select(sl),
        )
        out.run_dir = self.run_dir
        return out

    # -- files
    def state(self) -> dict:
        """Everything needed to rebuild the model (:func:`torch_constraints.fileformat.state`)."""
        from .fileformat import state

        return state(self)

    def summary(self, x: Any = None) -> str:
        """Rank, options, eq. (10) per rank, what training chose and the learnt rows at the
        state ``x`` (Alg. 1: the dominant candidate row of each selection row), as text
        (:func:`torch_constraints.summary.summary`; ``torch-constraints inspect`` prints it)."""
        from .summary import summary

        return summary(self, x)

    def save(self, path: str | os.PathLike) -> str:
        """Write the model to ``path`` atomically and return the file's SHA-256
        (:func:`torch_constraints.fileformat.save`)."""
        from .fileformat import save

        return save(self, path)

    def export(self, path: str | os.PathLike, *, compiled: bool = False):
        """Write this one-problem model as a program that maps states ``x (N, P)`` to
        ``N~(x)``, ``A~(x)``, ``u~_ns(x)`` (and ``pi~(x)``) without this package:
        ``torch.export`` (``compiled=False``, read by ``torch.export.load``) or an AOTInductor
        package (``compiled=True``, read by ``torch._inductor.aoti_load_package`` or from C++)
        (:func:`torch_constraints.export.export`). Returns the path."""
        from .export import export

        return export(self, path, compiled=compiled)

    def to(self, device=None, dtype: torch.dtype | None = None) -> LearnedConstraints:
        """Move the model (in place) and return it."""
        for m in (self._ns, self._cm, self._policy):
            if m is not None:
                m.to(device=device, dtype=dtype)
        return self
