"""Input checks of the public API: tensors, their values, basis sizes, groups, features.

Every check raises ``TypeError`` or ``ValueError`` with a message naming the argument and what
was expected, e.g. ``ValueError("U has 149 rows but X has 150")``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from torch import Tensor

__all__ = ["as_tensor", "check_finite", "check_basis", "check_groups", "max_abs", "wrap_features"]


# Tensor dtypes accepted besides floating point ones (converted to the computation dtype).
_INT_DTYPES = (
    torch.bool, torch.uint8, torch.int8, torch.int16, torch.int32, torch.int64,
    torch.uint16, torch.uint32, torch.uint64,
)  # fmt: skip


def as_tensor(name: str, value: Any, dtype: torch.dtype, device) -> Tensor:
    """``value`` (a tensor or numpy array of real numbers, any layout or strides; or an
    array-like: nested lists or tuples of numbers, a pandas ``DataFrame`` or ``Series``, any
    object with ``__array__``) as a dense, contiguous ``dtype`` tensor on ``device``. Anything
    else raises ``TypeError`` (or ``ValueError`` for values that ``dtype`` cannot hold, or
    ragged lists), the message naming ``name``."""
    if not isinstance(value, (np.ndarray, Tensor)) and (
        isinstance(value, (list, tuple)) or hasattr(value, "__array__")
    ):
        try:
            value = np.asarray(value)
        except (ValueError, TypeError) as e:  # ragged nesting, unconvertible items
            raise ValueError(f"{name}: not a rectangular array of numbers ({e})") from None
        if value.dtype == object:
            raise TypeError(f"{name} must hold numbers only, got a mix of types (numpy dtype object)")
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
        raise TypeError(
            f"{name} must be a torch.Tensor, numpy.ndarray or array-like (list, DataFrame), "
            f"got {type(value).__name__}"
        )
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


def max_abs(dtype: torch.dtype) -> float:
    """The largest ``|value|`` accepted in ``dtype``: squared distances and squared norms of up
    to ~1e8 such terms stay finite (``sqrt(max) / 1e4``: 1.3e150 in float64, 1.8e15 in
    float32)."""
    return float(torch.finfo(dtype).max) ** 0.5 / 1e4


def check_finite(name: str, T: Tensor) -> None:
    """Every value of ``T`` finite, and none so large that its square overflows (``ValueError``
    naming ``name``)."""
    bad = ~torch.isfinite(T).all(-1)
    if bool(bad.any()):
        raise ValueError(f"{name} has {int(bad.sum())} row(s) with NaN or Inf values")
    if T.numel() and T.dtype.is_floating_point:
        big, lim = float(T.abs().max()), max_abs(T.dtype)
        if big > lim:
            raise ValueError(
                f"{name} has values up to {big:.3g} in magnitude; {str(T.dtype).replace('torch.', '')} "
                f"computations support at most {lim:.3g} (squares must not overflow): rescale {name}"
            )


def check_basis(name: str, value: Any, n: int) -> None:
    if value == "auto":
        return
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name} must be a positive int or 'auto', got {value!r}")
    if value > n:
        raise ValueError(
            f"{name}={value} basis functions but only {n} data points: "
            "give more points or fewer basis functions"
        )


def wrap_features(features: Callable | None, batched: bool) -> Callable | None:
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


def check_groups(groups: Any, N: int) -> Tensor | None:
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
