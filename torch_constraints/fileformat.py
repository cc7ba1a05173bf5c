"""The model file format: :func:`save` and :func:`load` of a
:class:`~torch_constraints.LearnedConstraints`.

A file is a ``torch.save`` of plain tensors and JSON-able values (format name, version, the
configuration, the two models' tensors, the policy's), read back with
``torch.load(weights_only=True)`` — loading never runs code from the file — and checked: a
SHA-256 over the contents, the shapes of the parts, and a prediction at the model's centres.
"""

from __future__ import annotations

import hashlib
import json
import os
import pickle
from collections.abc import Callable
from pathlib import Path

import torch
from torch import Tensor

from ._files import atomic_write
from .basis import RBFBasis
from .checks import wrap_features
from .features import JacobianRows
from .model import LearnedConstraints
from .models import ConstraintModel, NullSpaceComponent
from .policy import MLPPolicy, RBFPolicy

__all__ = ["FORMAT_VERSION", "save", "load", "load_checked", "state"]

#: version 2 adds each basis's per-column state scale; version 1 files (no scale) still load
FORMAT_VERSION = 2
_READABLE = (1, 2)
_FORMAT_NAME = "torch_constraints.LearnedConstraints"


def state(model: LearnedConstraints) -> dict:
    """Everything needed to rebuild ``model``, as tensors and JSON-able values."""
    ns_model, cm, feats = model.null_space_model, model.constraint_model, model.features
    ns = None
    if ns_model is not None:
        ns = {
            "centres": ns_model.basis.centres,
            "width": ns_model.basis.width,
            "state_scale": ns_model.basis.scale,
            "weight": ns_model.weight.detach(),
            "scale": ns_model.scale,
        }
    return {
        "format": _FORMAT_NAME,
        "version": FORMAT_VERSION,
        "config": json.dumps(model.config),
        "batched": model.batched,
        "has_features": model.algorithm == 1,
        # a JacobianRows is data (URDF text, links, rows): stored, and rebuilt by load()
        "features_spec": json.dumps(feats.spec()) if isinstance(feats, JacobianRows) else None,
        "ns": ns,
        "cm": {
            "centres": cm.basis.centres,
            "width": cm.basis.width,
            "state_scale": cm.basis.scale,
            "weights": [w.detach() for w in cm.weights],
            "active": cm.active,
            "row_dim": cm.row_dim,
        },
        "eq10": model.eq10 if model.batched else model.eq10[None],
        "ns_cost": model.ns_cost if model.batched else model.ns_cost[None],
        "policy": _policy_state(model.policy_model),
    }


def save(model: LearnedConstraints, path: str | os.PathLike) -> str:
    """Write ``model`` to ``path`` atomically (:func:`torch_constraints._files.atomic_write`: a
    temporary file, then a rename; an interrupted save leaves the earlier file intact), with a
    SHA-256 of the contents, which is returned. Features (Alg. 1) are code and are not stored
    (a :class:`~torch_constraints.features.JacobianRows` is, as its description):
    pass them again to :func:`load`."""
    st = _to_cpu(state(model))
    st["sha256"] = _digest(st)
    atomic_write(path, lambda f: torch.save(st, f))
    return st["sha256"]


def _policy_state(policy) -> dict | None:
    """The policy's tensors, or ``None``."""
    if policy is None:
        return None
    if isinstance(policy, RBFPolicy):
        b = policy.basis
        return {
            "kind": "rbf",
            "centres": b.centres,
            "width": b.width,
            "state_scale": b.scale,
            "weight": policy.weight.detach(),
        }
    params = {k: v.detach() for k, v in policy.w.items()}
    return {"kind": "mlp", "params": params, "mean": policy.mean, "std": policy.std}


def _policy_from_state(st: dict | None):
    if st is None:
        return None
    if st["kind"] == "rbf":
        return RBFPolicy(RBFBasis(st["centres"], st["width"], st.get("state_scale")), st["weight"])
    if st["kind"] == "mlp":
        return MLPPolicy(dict(st["params"]), st["mean"], st["std"])
    raise KeyError("policy kind")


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
    inconsistent file (shapes of the parts, the configuration's dimensions, widths) raises
    ``ValueError`` naming the file; a loaded model has predicted at its own centres. Models
    learnt with ``features`` (Alg. 1) need the same ``features`` callable again, unless it was
    a :class:`~torch_constraints.features.JacobianRows`: the file holds its description (URDF
    text, links, joints, rows) and load rebuilds it.
    """
    return load_checked(path, map_location, features)[0]


def load_checked(
    path: str | os.PathLike, map_location=None, features: Callable | None = None, sha256: str | None = None
) -> tuple[LearnedConstraints, str]:
    """:func:`load`, and the file's SHA-256; with ``sha256``, a file of another digest raises
    ``ValueError`` (a file that is not the one a manifest or sidecar names)."""
    path = Path(path)
    if path.is_dir():
        hint = "; it holds an ensemble: use load_ensemble()" if (path / "ensemble.json").is_file() else ""
        raise ValueError(f"{path} is a folder, not a model file{hint}")
    if not path.exists():
        raise FileNotFoundError(f"no model file at {path}")
    if not path.is_file():
        raise ValueError(f"{path} is not a regular file (a pipe or device?), not a model file")
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as e:
        if "Unsupported global" in str(e):
            raise ValueError(
                f"{path} holds Python objects other than tensors and plain values: not a "
                "torch_constraints model file (refused: loading never runs code from a file)"
            ) from None
        raise ValueError(f"{path} is not a readable torch_constraints model file (no tensors)") from None
    except Exception as e:  # zip errors of many kinds: one clear message
        raise ValueError(f"{path} is not a readable torch_constraints model file ({_reason(e)})") from None
    if not isinstance(state, dict) or state.get("format") != _FORMAT_NAME:
        raise ValueError(f"{path} is not a torch_constraints model file")
    version = state.get("version")
    if not isinstance(version, int) or version not in _READABLE:
        raise ValueError(f"{path} has format version {version!r}; this library reads versions {_READABLE}")
    digest = state.pop("sha256", None)
    if not isinstance(digest, str):
        raise ValueError(f"{path} has no checksum: not written by LearnedConstraints.save()")
    if digest != _digest(state):
        raise ValueError(f"{path} is corrupted (its checksum does not match its contents)")
    if sha256 is not None and digest != sha256:
        raise ValueError(f"{path} is not the model file that was saved with it (another SHA-256)")
    try:
        model = _from_state(state, features, map_location)
        _smoke_test(model)
        return model, digest
    except ValueError as e:
        if str(path) in str(e):
            raise
        raise ValueError(f"{path}: {e}") from None
    except KeyError as e:
        raise ValueError(f"{path} is an incomplete torch_constraints model file (missing {e})") from None
    except Exception as e:  # a field of another type or shape: one clear message
        raise ValueError(f"{path} is an inconsistent model file ({_reason(e)})") from None


def _reason(e: BaseException) -> str:
    """``Type: first line of the message``, without advice to load unsafely."""
    line = str(e).strip().splitlines()[0] if str(e).strip() else ""
    if "weights_only" in line:
        line = "not a plain tensor file"
    return f"{type(e).__name__}: {line}" if line else type(e).__name__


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
    c = model.constraint_model.basis.centres
    if c.ndim != 3:
        raise ValueError(f"constraint centres must have shape (B, M, P), got {tuple(c.shape)}")
    X = c if model.batched else c[0]
    if model.algorithm == 1:
        return  # user code: not run on load
    outs = [model.projection(X)]
    if model.null_space_model is not None:
        outs.append(model.null_space_component(X))
    if model.policy_model is not None:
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
    if state["version"] >= 2:
        parts.append(("constraint state scale", c["state_scale"], (B, P)))
    parts += [(f"row {s} weights", W, (B, M, R - 1)) for s, W in enumerate(c["weights"])]
    if n is not None:
        W = n["weight"]
        if not isinstance(W, Tensor) or W.ndim != 3:
            raise ValueError(f"u_ns weights must have shape (B, M, Q), got {shape(W)}")
        M_ns, Q = W.shape[1], W.shape[2] if state["has_features"] else R
        parts += [("u_ns weights", W, (B, M_ns, Q)), ("u_ns centres", n["centres"], (B, M_ns, P))]
        parts += [("u_ns width", n["width"], (B,)), ("u_ns scale", n["scale"], (B,))]
        if state["version"] >= 2:
            parts.append(("u_ns state scale", n["state_scale"], (B, P)))
    for name, t, want in parts:
        if not isinstance(t, Tensor) or tuple(t.shape) != want:
            raise ValueError(f"{name} must have shape {want}, got {shape(t)}")
    for name, t, _ in parts:  # widths and state scales: positive and finite
        if "width" in name or "state scale" in name:
            if not bool((torch.isfinite(t) & (t > 0)).all()):
                raise ValueError(f"{name} must be positive and finite")
    S = len(c["weights"])
    E = state["eq10"]
    if not isinstance(E, Tensor) or E.ndim != 2 or E.shape[0] != B or not S + 1 <= E.shape[1] <= R + 1:
        raise ValueError(f"eq10 must have shape ({B}, K) with {S + 1} <= K <= {R + 1}, got {shape(E)}")
    if not isinstance(state["ns_cost"], Tensor) or tuple(state["ns_cost"].shape) != (B,):
        raise ValueError(f"ns_cost must have shape ({B},), got {shape(state['ns_cost'])}")
    config = json.loads(state["config"])
    if not isinstance(config, dict):
        raise ValueError("its config must be a JSON object")
    dims = [("state_dim", P)]
    if n is not None or not state["has_features"]:
        dims.append(("action_dim", n["weight"].shape[2] if n is not None else R))
    for key, want in dims:
        if key in config and config[key] != want:
            raise ValueError(f"its config says {key}={config[key]!r}, its tensors {want}")


def _from_state(state: dict, features: Callable | None, map_location=None) -> LearnedConstraints:
    """The model of a checked file state (any error is turned into ``ValueError`` by :func:`load`)."""
    config = json.loads(state["config"])
    batched = bool(state["batched"])
    c = state["cm"]
    spec = state.get("features_spec")
    if state["has_features"] and features is None and spec is not None:
        features = JacobianRows.from_spec(json.loads(spec), device=map_location)
    if state["has_features"] and features is None:
        raise ValueError("it holds an Alg. 1 model: pass its features= to load()")
    feats = wrap_features(features, batched) if state["has_features"] else None
    _check_shapes(state)
    cm = ConstraintModel(
        RBFBasis(c["centres"], c["width"], c.get("state_scale")),
        list(c["weights"]),
        c["active"],
        int(c["row_dim"]),
        feats,
    )
    ns = None
    if state["ns"] is not None:
        n = state["ns"]
        ns = NullSpaceComponent(
            RBFBasis(n["centres"], n["width"], n.get("state_scale")), n["weight"], n["scale"]
        )
    policy = _policy_from_state(state.get("policy"))
    return LearnedConstraints(ns, cm, batched, config, state["eq10"], state["ns_cost"], features, policy)


# ---------------------------------------------------------------------------- learning
