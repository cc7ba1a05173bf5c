"""Public API: :func:`learn_constraints`, :class:`LearnedConstraints`, :func:`load`."""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from .basis import CENTRES, RBFBasis
from .models import OBJECTIVES, ConstraintModel, NullSpaceComponent
from .policy import POLICY_MODELS, MLPPolicy, RBFPolicy, fit_policy
from .solvers import SOLVERS
from .trainer import REFINES, Trainer

__all__ = ["learn_constraints", "LearnedConstraints", "load", "FORMAT_VERSION"]

FORMAT_VERSION = 1
_FORMAT_NAME = "torch_constraints.LearnedConstraints"
ROW_MODELS = ("auto", "constant", "mixed", "rbf")


# ---------------------------------------------------------------------------- input checks
# Tensor dtypes accepted besides floating point ones (converted to the computation dtype).
_INT_DTYPES = (
    torch.bool, torch.uint8, torch.int8, torch.int16, torch.int32, torch.int64,
    torch.uint16, torch.uint32, torch.uint64,
)  # fmt: skip


def _as_tensor(name: str, value: Any, dtype: torch.dtype, device) -> Tensor:
    """``value`` (a tensor or numpy array of real numbers, any layout or strides) as a dense,
    contiguous ``dtype`` tensor on ``device``. Anything else raises ``TypeError`` (or
    ``ValueError`` for values that ``dtype`` cannot hold), the message naming ``name``."""
    if isinstance(value, np.ndarray):
        if isinstance(value, np.ma.MaskedArray):
            if np.ma.getmaskarray(value).any():
                raise ValueError(f"{name} is a masked array with masked entries: fill or drop them first")
            value = np.ma.getdata(value)
        if value.dtype.kind not in "biuf":
            raise TypeError(f"{name} must hold real numbers, got a numpy array of dtype {value.dtype}")
        if value.dtype.kind == "f" and value.dtype.itemsize > 8:  # long double: torch has none
            with np.errstate(over="ignore"):
                value = value.astype(np.float64)
        if not value.dtype.isnative:  # big-endian data: torch reads native byte order only
            value = value.astype(value.dtype.newbyteorder("="))
        if not (value.flags.c_contiguous and value.flags.writeable) or min(value.strides, default=0) < 0:
            value = value.copy(order="C")  # torch wants writeable arrays, no negative strides
        value = torch.from_numpy(np.asarray(value))
    elif not isinstance(value, Tensor):
        raise TypeError(f"{name} must be a torch.Tensor or numpy.ndarray, got {type(value).__name__}")
    if value.is_nested or value.layout != torch.strided:
        kind = "a nested" if value.is_nested else f"a {value.layout}"
        raise TypeError(f"{name} must be a dense tensor, got {kind} tensor")
    if value.is_quantized:
        raise TypeError(f"{name} must not be quantized, got dtype {value.dtype}")
    if value.is_complex():
        raise TypeError(f"{name} must be real, got dtype {value.dtype}")
    if not (value.dtype.is_floating_point or value.dtype in _INT_DTYPES):
        raise TypeError(f"{name} must hold real numbers, got dtype {value.dtype}")
    if value.device.type == "meta":
        raise ValueError(f"{name} is a meta tensor: it has no values")
    out = value.detach().to(device=device, dtype=dtype).contiguous()
    if value.dtype.is_floating_point and out.numel() and not bool(torch.isfinite(out).all()):
        if bool(torch.isfinite(value).all()):
            raise ValueError(
                f"{name} has values beyond the range of {dtype} "
                f"(largest |{name}| = {float(value.abs().max()):.3g})"
            )
    return out


def _max_abs(dtype: torch.dtype) -> float:
    """The largest ``|value|`` accepted in ``dtype``: squared distances and squared norms of up
    to ~1e8 such terms stay finite (``sqrt(max) / 1e4``: 1.3e150 in float64, 1.8e15 in
    float32)."""
    return float(torch.finfo(dtype).max) ** 0.5 / 1e4


def _check_finite(name: str, T: Tensor) -> None:
    """Every value of ``T`` finite, and none so large that its square overflows (``ValueError``
    naming ``name``)."""
    bad = ~torch.isfinite(T).all(-1)
    if bool(bad.any()):
        raise ValueError(f"{name} has {int(bad.sum())} row(s) with NaN or Inf values")
    if T.numel() and T.dtype.is_floating_point:
        big, lim = float(T.abs().max()), _max_abs(T.dtype)
        if big > lim:
            raise ValueError(
                f"{name} has values up to {big:.3g} in magnitude; {str(T.dtype).replace('torch.', '')} "
                f"computations support at most {lim:.3g} (squares must not overflow): rescale {name}"
            )


def _check_choice(name: str, value: Any, choices: tuple) -> None:
    if value not in choices:
        raise ValueError(f"{name} must be one of {choices}, got {value!r}")


def _check_basis(name: str, value: Any, n: int) -> None:
    if value == "auto":
        return
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name} must be a positive int or 'auto', got {value!r}")
    if value > n:
        raise ValueError(
            f"{name}={value} basis functions but only {n} data points: "
            "give more points or fewer basis functions"
        )


def _wrap_features(features: Callable | None, batched: bool) -> Callable | None:
    """Internal ``Phi``: ``X (B, N, P) -> (B, N, R, Q)`` from the user's per-point map
    ``X (N, P) -> (N, R, Q)`` (applied to all points of all problems at once)."""
    if features is None:
        return None
    if not callable(features):
        raise TypeError(f"features must be callable X (N, P) -> Phi (N, R, Q), got {type(features).__name__}")

    def phi(Xb: Tensor) -> Tensor:
        B, N, P = Xb.shape
        out = features(Xb.reshape(B * N, P))
        if not isinstance(out, Tensor) or out.ndim != 3 or out.shape[0] != B * N:
            shape = tuple(out.shape) if isinstance(out, Tensor) else type(out).__name__
            raise ValueError(f"features must map X (N, P) to Phi (N, R, Q); got {shape} for N={B * N}")
        return out.to(Xb.dtype).reshape(B, N, *out.shape[1:])

    return phi


# ---------------------------------------------------------------------------- the model
class LearnedConstraints:
    """A learnt task-space constraint: ``u_ns`` (step 1), the rows of ``A`` and the projection.

    For one problem (2-D input) predictions take ``X (N, P)`` and return ``(N, ...)``; for a
    batch of ``B`` independent problems (3-D input) they take ``X (B, N, P)`` and return
    ``(B, N, ...)``, rows zero-padded to the largest rank. ``model[b]`` is problem ``b`` alone.

    Attributes:
        rank: the learnt rank ``S`` (one problem).
        ranks: ``(B,)`` ranks.
        eq10: eq. (10) on the training data after ``0, 1, ...`` rows, ``(S_max + 1,)`` or
            ``(B, S_max + 1)`` (normalised units; ``nan`` past the last row tried).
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
    ):
        self._ns, self._cm, self.batched, self.config = ns, cm, batched, config
        self._eq10, self._ns_cost, self._user_features = eq10, ns_cost, features
        #: the tensorboard run folder of training (``log_dir=``), else ``None``
        self.run_dir: str | None = None
        #: what training did (a :class:`~torch_constraints.trainer.TrainInfo`: row model and
        #: ridge per problem, ...), set by :func:`learn_constraints`; not saved by :meth:`save`
        self.train_info = None
        self._policy: RBFPolicy | MLPPolicy | None = None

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
    def _X(self, X: Any) -> Tensor:
        X = _as_tensor("X", X, self.dtype, self.device)
        want = 3 if self.batched else 2
        if X.ndim != want:
            shape = "(B, N, P)" if self.batched else "(N, P)"
            raise ValueError(f"X must have shape {shape}, got {tuple(X.shape)}")
        P = self._cm.basis.centres.shape[-1]
        if X.shape[-1] != P:
            raise ValueError(f"X has {X.shape[-1]} columns but the model was trained on P={P}")
        if self.batched and X.shape[0] != self.batch_size:
            raise ValueError(f"X has {X.shape[0]} problems but the model has B={self.batch_size}")
        _check_finite("X", X)
        return X if self.batched else X[None]

    def _out(self, T: Tensor) -> Tensor:
        return T if self.batched else T[0]

    @torch.no_grad()
    def constraint(self, X: Any) -> Tensor:
        """``A~(x)``: ``(N, S, Q)`` (or ``(B, N, S_max, Q)``) — the rows (Alg. 2) or
        ``Lam Phi`` (Alg. 1)."""
        A = self._cm.constraint(self._X(X))
        return self._out(A if self.batched else A[:, :, : self.rank])

    @torch.no_grad()
    def selection(self, X: Any) -> Tensor:
        """``Lam(x)`` ``(N, S, R)`` of an Alg. 1 model (candidate-row weights)."""
        if self._cm.features is None:
            raise AttributeError("selection() is defined for models learnt with features (Alg. 1)")
        L = self._cm.selection(self._X(X))
        return self._out(L if self.batched else L[:, :, : self.rank])

    @torch.no_grad()
    def projection(self, X: Any) -> Tensor:
        """Eq. (3): ``N~(x) = I - A~^+ A~``, ``(N, Q, Q)`` (or ``(B, N, Q, Q)``)."""
        return self._out(self._cm.projection(self._X(X)))

    @torch.no_grad()
    def null_space_component(self, X: Any) -> Tensor:
        """``u~_ns(x) = W^T beta(x)`` (step 1, eq. 6), ``(N, Q)`` (or ``(B, N, Q)``)."""
        if self._ns is None:
            raise RuntimeError(
                "this model was given a precomputed null_space_component: it has no u_ns model"
            )
        return self._out(self._ns(self._X(X)))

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
        solve) or ``"mlp"`` (LBFGS). Returns ``self``; then :meth:`policy` predicts."""
        _check_choice("policy", policy, POLICY_MODELS)
        Xt = self._X(X)
        if u_ns is None:
            if self._ns is None:
                raise ValueError("this model has no u_ns model: pass u_ns= to fit_policy")
            with torch.no_grad():
                Uns = self._ns(Xt)
        else:
            Uns = _as_tensor("u_ns", u_ns, self.dtype, self.device)
            Uns = Uns if self.batched else Uns[None]
            if Uns.shape[:2] != Xt.shape[:2] or Uns.shape[-1] != self.config["action_dim"]:
                raise ValueError(f"u_ns must have shape (..., {Xt.shape[1]}, Q), got {tuple(Uns.shape)}")
            _check_finite("u_ns", Uns)
        _check_basis("policy_basis", policy_basis, Xt.shape[1])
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
        return self._out(self._policy(self._X(X)))

    # -- indexing
    def __getitem__(self, b: int) -> LearnedConstraints:
        if not isinstance(b, (int, np.integer)):
            raise TypeError(f"index must be an int, got {type(b).__name__}")
        if not -self.batch_size <= b < self.batch_size:
            raise IndexError(f"problem {b} out of range for B={self.batch_size}")
        b = int(b) % self.batch_size
        sl = slice(b, b + 1)
        ns = None
        if self._ns is not None:
            ns = NullSpaceComponent(
                _basis_slice(self._ns.basis, sl),
                self._ns.weight.detach()[sl].clone(),
                self._ns.scale[sl].clone(),
            )
        r = int(self._cm.ranks[b])
        cm = ConstraintModel(
            _basis_slice(self._cm.basis, sl),
            [w.detach()[sl].clone() for w in list(self._cm.weights)[:r]],
            self._cm.active[sl, :r].clone(),
            self._cm.row_dim,
            self._cm.features,
        )
        out = LearnedConstraints(
            ns,
            cm,
            False,
            dict(self.config),
            self._eq10[sl].clone(),
            self._ns_cost[sl].clone(),
            self._user_features,
        )
        out._policy = _policy_from_state(_policy_state(self._policy, sl))
        out.run_dir = self.run_dir
        return out

    # -- files
    def state(self) -> dict:
        """Everything needed to rebuild the model, as tensors and JSON-able values."""
        ns = None
        if self._ns is not None:
            ns = {
                "centres": self._ns.basis.centres,
                "width": self._ns.basis.width,
                "weight": self._ns.weight.detach(),
                "scale": self._ns.scale,
            }
        return {
            "format": _FORMAT_NAME,
            "version": FORMAT_VERSION,
            "config": json.dumps(self.config),
            "batched": self.batched,
            "has_features": self._cm.features is not None,
            "ns": ns,
            "cm": {
                "centres": self._cm.basis.centres,
                "width": self._cm.basis.width,
                "weights": [w.detach() for w in self._cm.weights],
                "active": self._cm.active,
                "row_dim": self._cm.row_dim,
            },
            "eq10": self._eq10,
            "ns_cost": self._ns_cost,
            "policy": _policy_state(self._policy),
        }

    def save(self, path: str | os.PathLike) -> None:
        """Write the model to ``path`` atomically (a temporary file, then a rename: an
        interrupted save leaves an earlier file intact). Features (Alg. 1) are code and are not
        stored: pass them again to :func:`load`."""
        path = Path(path)
        state = _to_cpu(self.state())
        state["sha256"] = _digest(state)
        fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent or ".")
        try:
            with os.fdopen(fd, "wb") as f:
                torch.save(state, f)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
        except BaseException:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise

    def to(self, device=None, dtype: torch.dtype | None = None) -> LearnedConstraints:
        """Move the model (in place) and return it."""
        for m in (self._ns, self._cm, self._policy):
            if m is not None:
                m.to(device=device, dtype=dtype)
        return self


def _policy_state(policy, sl: slice = slice(None)) -> dict | None:
    """The policy's tensors (problems ``sl``), or ``None``."""
    if policy is None:
        return None
    if isinstance(policy, RBFPolicy):
        b = policy.basis
        return {
            "kind": "rbf",
            "centres": b.centres[sl].clone(),
            "width": b.width[sl].clone(),
            "weight": policy.weight.detach()[sl].clone(),
        }
    params = {k: v.detach()[sl].clone() for k, v in policy.w.items()}
    return {"kind": "mlp", "params": params, "mean": policy.mean[sl].clone(), "std": policy.std[sl].clone()}


def _policy_from_state(st: dict | None):
    if st is None:
        return None
    if st["kind"] == "rbf":
        return RBFPolicy(RBFBasis(st["centres"], st["width"]), st["weight"])
    if st["kind"] == "mlp":
        return MLPPolicy(dict(st["params"]), st["mean"], st["std"])
    raise KeyError("policy kind")


def _basis_slice(basis: RBFBasis, sl: slice) -> RBFBasis:
    return RBFBasis(basis.centres[sl].clone(), basis.width[sl].clone())


def _to_cpu(obj):
    if isinstance(obj, Tensor):
        return obj.detach().cpu()
    if isinstance(obj, dict):
        return {k: _to_cpu(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_to_cpu(v) for v in obj]
    return obj


def load(path: str | os.PathLike, map_location=None, features: Callable | None = None) -> LearnedConstraints:
    """Load a model written by :meth:`LearnedConstraints.save`.

    Loading never runs code from the file (``torch.load(weights_only=True)``). A truncated,
    corrupted (SHA-256 of the contents, written by :meth:`LearnedConstraints.save`), foreign or
    inconsistent file raises ``ValueError`` naming the file; a loaded model has predicted at its
    own centres. Models learnt with ``features`` (Alg. 1)
    need the same ``features`` callable again.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no model file at {path}")
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as e:  # pickle/zip errors of many kinds: one clear message
        raise ValueError(
            f"{path} is not a readable torch_constraints model file ({type(e).__name__}: {e})"
        ) from None
    if not isinstance(state, dict) or state.get("format") != _FORMAT_NAME:
        raise ValueError(f"{path} is not a torch_constraints model file")
    version = state.get("version")
    if not isinstance(version, int) or version != FORMAT_VERSION:
        raise ValueError(
            f"{path} has format version {version!r}; this library reads version {FORMAT_VERSION}"
        )
    digest = state.pop("sha256", None)
    if not isinstance(digest, str):
        raise ValueError(f"{path} has no checksum: not written by LearnedConstraints.save()")
    if digest != _digest(state):
        raise ValueError(f"{path} is corrupted (its checksum does not match its contents)")
    try:
        model = _from_state(state, features)
        _smoke_test(model)
        return model
    except ValueError as e:
        if str(path) in str(e):
            raise
        raise ValueError(f"{path}: {e}") from None
    except KeyError as e:
        raise ValueError(f"{path} is an incomplete torch_constraints model file (missing {e})") from None
    except Exception as e:  # a field of another type or shape: one clear message
        raise ValueError(f"{path} is an inconsistent model file ({type(e).__name__}: {e})") from None


def _digest(state: dict) -> str:
    """SHA-256 over the state's keys, values and tensor bytes (in a fixed order): a changed
    bit anywhere in a saved model is detected on load."""
    h = hashlib.sha256()

    def walk(obj):
        if isinstance(obj, dict):
            for k in sorted(obj, key=str):
                h.update(repr(k).encode())
                walk(obj[k])
        elif isinstance(obj, (list, tuple)):
            h.update(f"[{len(obj)}".encode())
            for v in obj:
                walk(v)
        elif isinstance(obj, Tensor):
            # a clone, not .contiguous(): a size-1 dimension keeps any stride there (a
            # corrupted file can hold one), which the byte view below refuses
            t = obj.detach().cpu().clone(memory_format=torch.contiguous_format)
            h.update(f"T{t.dtype}{tuple(t.shape)}".encode())
            h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes() if t.numel() else b"")
        else:
            h.update(repr(obj).encode())

    walk(state)
    return h.hexdigest()


def _smoke_test(model: LearnedConstraints) -> None:
    """Predict at the model's own RBF centres: a file whose parts do not fit together fails
    here, with a clear error, rather than at the user's first prediction."""
    c = model._cm.basis.centres
    if c.ndim != 3:
        raise ValueError(f"constraint centres must have shape (B, M, P), got {tuple(c.shape)}")
    X = c if model.batched else c[0]
    if model._cm.features is not None:
        return  # user code: not run on load
    outs = [model.projection(X)]
    if model._ns is not None:
        outs.append(model.null_space_component(X))
    if model._policy is not None:
        outs.append(model.policy(X))
    if not all(bool(torch.isfinite(o).all()) for o in outs):
        raise ValueError("its predictions are not finite")


def _check_shapes(state: dict) -> None:
    """The parts of a file state fit together: ``(B, M, P)`` centres, ``(B,)`` widths, rows
    ``(B, M, R - 1)``, ``active (B, S)``, u_ns weights ``(B, M_ns, Q)`` with ``Q = R`` for
    Alg. 2 (``ValueError`` naming the part)."""
    c, n = state["cm"], state["ns"]
    for name, part in (("cm", c), ("ns", n)):
        if not (isinstance(part, dict) or (name == "ns" and part is None)):
            raise ValueError(f"its {name!r} entry must be a dict, got {type(part).__name__}")
    if not isinstance(c["weights"], (list, tuple)):
        raise ValueError(f"its row weights must be a list, got {type(c['weights']).__name__}")
    shape = lambda t: tuple(t.shape) if isinstance(t, Tensor) else type(t).__name__  # noqa: E731
    C = c["centres"]
    if not isinstance(C, Tensor) or C.ndim != 3:
        raise ValueError(f"constraint centres must have shape (B, M, P), got {shape(C)}")
    B, M, P = C.shape
    R = c["row_dim"]
    if type(R) is not int or R < 1:  # save() writes a plain int
        raise ValueError(f"row_dim must be a positive int, got {R!r}")
    parts = [("constraint width", c["width"], (B,)), ("active", c["active"], (B, len(c["weights"])))]
    parts += [(f"row {s} weights", W, (B, M, R - 1)) for s, W in enumerate(c["weights"])]
    if n is not None:
        W = n["weight"]
        if not isinstance(W, Tensor) or W.ndim != 3:
            raise ValueError(f"u_ns weights must have shape (B, M, Q), got {shape(W)}")
        M_ns, Q = W.shape[1], W.shape[2] if state["has_features"] else R
        parts += [("u_ns weights", W, (B, M_ns, Q)), ("u_ns centres", n["centres"], (B, M_ns, P))]
        parts += [("u_ns width", n["width"], (B,)), ("u_ns scale", n["scale"], (B,))]
    for name, t, want in parts:
        if not isinstance(t, Tensor) or tuple(t.shape) != want:
            raise ValueError(f"{name} must have shape {want}, got {shape(t)}")


def _from_state(state: dict, features: Callable | None) -> LearnedConstraints:
    """The model of a checked file state (any error is turned into ``ValueError`` by :func:`load`)."""
    config = json.loads(state["config"])
    batched = bool(state["batched"])
    c = state["cm"]
    if state["has_features"] and features is None:
        raise ValueError("it holds an Alg. 1 model: pass its features= to load()")
    feats = _wrap_features(features, batched) if state["has_features"] else None
    _check_shapes(state)
    cm = ConstraintModel(
        RBFBasis(c["centres"], c["width"]),
        list(c["weights"]),
        c["active"],
        int(c["row_dim"]),
        feats,
    )
    ns = None
    if state["ns"] is not None:
        n = state["ns"]
        ns = NullSpaceComponent(RBFBasis(n["centres"], n["width"]), n["weight"], n["scale"])
    model = LearnedConstraints(ns, cm, batched, config, state["eq10"], state["ns_cost"], features)
    model._policy = _policy_from_state(state.get("policy"))
    return model


# ---------------------------------------------------------------------------- learning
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
    solver: str = "lm",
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
        solver: ``"lm"`` or ``"lbfgs"``.
        groups: optional ``(N,)`` integer labels of the points, e.g. the trajectory of each
            sample: model selection then holds out whole groups. Recommended for trajectory
            data (neighbouring samples of one trajectory look alike to a random split).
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
            by leave-one-out eq. 10) and ``A~``, in closed form, at the rank step 3 chose.
            Table I at M = 16: sinusoidal median NPPE 1.4 -> 0.25 ×10⁻² (see the README);
            ``model.train_info.refined`` says which problems were refitted.
        **trainer_options: further :class:`~torch_constraints.trainer.Trainer` options.

    Returns:
        a :class:`LearnedConstraints`.

    Performance:
        one problem of a few hundred points is thousands of tiny tensor operations: on a
        machine with few cores ``torch.set_num_threads(1)`` makes it faster (a Table I trial:
        0.12 s, against 0.16–0.7 s with two threads on a busy 2-core machine). Independent
        problems batched as ``(B, N, P)`` are solved together; a batch of at least 16
        problems per torch thread is split over the threads, each part one batched solve
        with one torch thread (``workers=`` option of the
        :class:`~torch_constraints.trainer.Trainer`; ``workers=1`` keeps one solve).

    Example:
        >>> import torch_constraints as tc
        >>> from torch_constraints.systems import toy
        >>> d = toy.generate("linear", 150, seed=1)[0]
        >>> model = tc.learn_constraints(d.X, d.U)
        >>> model.rank
        1
    """
    if dtype not in (torch.float32, torch.float64):
        raise ValueError(f"dtype must be torch.float32 or torch.float64, got {dtype}")
    X = _as_tensor("X", X, dtype, device)
    U = _as_tensor("U", U, dtype, device)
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
        raise ValueError(f"U has {U.shape[1]} rows but X has {X.shape[1]}")
    B, N, P = X.shape
    Q = U.shape[-1]
    if B == 0 or N == 0 or P == 0 or Q == 0:
        raise ValueError(f"X and U must be non-empty, got X {tuple(X.shape)} and U {tuple(U.shape)}")
    _check_finite("X", X)
    _check_finite("U", U)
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
    _check_basis("ns_basis", ns_basis, N)
    _check_basis("constraint_basis", constraint_basis, N)
    _check_choice("centres", centres, CENTRES)
    _check_choice("objective", objective, OBJECTIVES)
    _check_choice("row_model", row_model, ROW_MODELS)
    _check_choice("solver", solver, SOLVERS)
    _check_choice("refine", refine, REFINES)
    if max_rank is not None and (
        isinstance(max_rank, bool) or not isinstance(max_rank, (int, np.integer)) or max_rank < 0
    ):
        raise ValueError(f"max_rank must be a non-negative int or None, got {max_rank!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise TypeError(f"seed must be an int, got {type(seed).__name__}")
    U_ns = None
    if null_space_component is not None:
        U_ns = _as_tensor("null_space_component", null_space_component, dtype, device)
        if not batched:
            U_ns = U_ns[None]
        if U_ns.shape != U.shape:
            raise ValueError(
                f"null_space_component must have the shape of U {tuple(U.shape)}, got {tuple(U_ns.shape)}"
            )
        _check_finite("null_space_component", U_ns)
    phi = _wrap_features(features, batched)
    if phi is not None:
        Phi = phi(X[:, :1])
        if Phi.shape[-1] != Q:
            raise ValueError(
                f"features must give candidate rows with Q={Q} columns, got {tuple(Phi.shape[2:])}"
            )

    groups = _check_groups(groups, X.shape[1])
    if not isinstance(state_dependent, bool):
        raise TypeError(f"state_dependent must be a bool, got {type(state_dependent).__name__}")
    if not state_dependent:
        constraint_basis = 1
    if policy is not None:
        _check_choice("policy", policy, POLICY_MODELS)
        _check_basis("policy_basis", policy_basis, N)

    writer = run_dir = None
    if log_dir is not None:
        from torch.utils.tensorboard import SummaryWriter

        from .monitor import new_run_dir

        run_dir = new_run_dir(log_dir, run_name, algorithm=1 if phi is not None else 2, batch=B)
        writer = SummaryWriter(log_dir=run_dir)
    trainer = Trainer(
        ns_basis=ns_basis,
        constraint_basis=constraint_basis,
        centres=centres,
        max_rank=max_rank,
        objective=objective,
        row_model=row_model,
        solver=solver,
        seed=int(seed),
        groups=groups,
        progress=progress,
        writer=writer,
        refine=refine,
        **trainer_options,
    )
    ns, cm, U_ns_fit, info = trainer.fit(X, U, phi, U_ns)
    config = {
        "ns_basis": info.ns_basis,
        "constraint_basis": info.constraint_basis,
        "centres": centres,
        "objective": objective,
        "row_model": row_model,
        "solver": solver,
        "refine": refine,
        "seed": int(seed),
        "dtype": str(dtype).replace("torch.", ""),
        "state_dim": P,
        "action_dim": Q,
    }
    model = LearnedConstraints(ns, cm, batched, config, info.eq10, info.ns_cost, features)
    model.train_info = info
    if policy is not None:
        model.fit_policy(
            X if batched else X[0],
            U_ns_fit if batched else U_ns_fit[0],
            policy=policy,
            policy_basis=policy_basis,
            centres=centres,
            seed=int(seed),
        )
    if writer is not None:
        from .monitor import log_training

        try:
            log_training(writer, info, model, X, U)
        finally:
            writer.close()
        model.run_dir = run_dir
    return model


def _check_groups(groups: Any, N: int) -> Tensor | None:
    """``groups`` as a ``(N,)`` int64 CPU tensor with at least two distinct labels."""
    if groups is None:
        return None
    try:
        g = torch.as_tensor(np.asarray(groups))
    except (TypeError, ValueError) as e:
        raise TypeError(f"groups must be an array of integer labels: {e}") from None
    if g.dtype.is_floating_point or g.dtype.is_complex or g.dtype == torch.bool:
        raise TypeError(f"groups must hold integer labels, got dtype {g.dtype}")
    if g.shape != (N,):
        raise ValueError(f"groups must have shape ({N},) (one label per point), got {tuple(g.shape)}")
    if torch.unique(g).numel() < 2:
        raise ValueError("groups must hold at least two distinct labels (one is held out)")
    return g.long()
