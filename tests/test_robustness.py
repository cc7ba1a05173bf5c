"""Robustness (issue 7): property-based tests of :func:`torch_constraints.learn_constraints`,
:func:`torch_constraints.read_recording` and :func:`torch_constraints.load`, numerical edge
cases, determinism and model-file versions.

Hypothesis profiles (``HYPOTHESIS_PROFILE``):

* ``ci`` (default): bounded and derandomised (the same examples every run); the whole file
  runs in about a minute at ``OMP_NUM_THREADS=1`` on a 2-core machine;
* ``long``: random examples, 2 400 in all (``HYPOTHESIS_PROFILE=long pytest
  tests/test_robustness.py --hypothesis-show-statistics``).

Every ``learn_constraints`` example is tiny (N <= 40, a few RBFs, ``max_iter=10``,
``select_iter=5``) and runs under a wall-clock alarm: a hang fails the test instead of
blocking it.

Known failures are strict ``xfail`` tests (section "known failures"; one left). The property
strategies draw every input they can build, including the once-known failures now fixed
(tiny and huge magnitudes, float32 with L-BFGS or with fewer distinct states than RBFs).
"""

from __future__ import annotations

import contextlib
import io
import math
import os
import re
import signal
import struct
import tempfile
import warnings
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, Phase, event, example, given, note, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from torch import Tensor

import torch_constraints as tc
from torch_constraints.checks import max_abs as _max_abs
from torch_constraints.metrics import nppe
from torch_constraints.systems import toy
from torch_constraints.systems.planar_arm import PlanarArm

# --------------------------------------------------------------------------- profiles
_HEALTH = [HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much]
settings.register_profile(
    "ci", deadline=None, derandomize=True, database=None, print_blob=True, suppress_health_check=_HEALTH
)
settings.register_profile("long", deadline=None, print_blob=True, suppress_health_check=_HEALTH)
PROFILE = os.environ.get("HYPOTHESIS_PROFILE", "ci")
if PROFILE not in ("ci", "long"):
    PROFILE = "ci"
#: examples per property test and profile (long: 2 400 in all)
EXAMPLES = {
    "learn": {"ci": 100, "long": 1200},
    "read": {"ci": 150, "long": 800},
    "load": {"ci": 60, "long": 400},
    "mutate": {"ci": 30, "long": 200},
}


def _examples(test: str) -> settings:
    return settings(settings.get_profile(PROFILE), max_examples=EXAMPLES[test][PROFILE])


#: wall-clock bound of one example (the tiny problems take well under a second)
EXAMPLE_SECONDS = 60

#: argument names an error message must mention (one of them)
ARGUMENTS = re.compile(
    r"\b(X|U|ns_basis|constraint_basis|null_space_component|features|max_rank|dtype|seed|groups"
    r"|centres|objective|row_model|solver)\b"
)

FAST = dict(max_iter=10, select_iter=5)


@contextlib.contextmanager
def time_limit(seconds: float, what: str = "example"):
    """Raise ``TimeoutError`` if the block runs longer than ``seconds`` (SIGALRM: the solver
    loops run Python code between tensor ops, so the alarm gets through)."""

    def handler(signum, frame):
        raise TimeoutError(f"{what} ran over {seconds} s: an unbounded loop?")

    old = signal.signal(signal.SIGALRM, handler)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


# --------------------------------------------------------------------------- learn: inputs
NP_DTYPES = ["float64", "float32", "float16", "int64", "int32", "int16", "int8", "uint8", "bool"]
TORCH_DTYPES = {
    "float64": torch.float64,
    "float32": torch.float32,
    "float16": torch.float16,
    "bfloat16": torch.bfloat16,
    "int64": torch.int64,
    "int32": torch.int32,
    "uint8": torch.uint8,
    "bool": torch.bool,
}
SPECIALS = [math.nan, math.inf, -math.inf, 0.0, -0.0, 1e308, -1e200, 5e-324, 1e-300, 1e100]


FAULTS = [
    "empty", "nonfinite", "extreme", "bad_basis", "few_points", "bad_max_rank", "bad_uns",
    "bad_groups", "bad_option", "mismatch", "bad_type", "bad_features",
]  # fmt: skip


@st.composite
def learn_specs(draw) -> dict:
    """A small description of one ``learn_constraints`` call; :func:`_materialise` builds it.

    About half the examples are valid calls (of any dtype, layout, magnitude within range,
    with constant or duplicated states, ...); the others carry one ``fault``."""
    spec: dict = {"fault": draw(st.sampled_from([None] * len(FAULTS) + FAULTS))}
    fault = spec["fault"]
    spec["batch"] = draw(st.sampled_from([None, None, 1, 2]))
    n, p, q = draw(st.integers(1, 40)), draw(st.integers(1, 4)), draw(st.integers(1, 4))
    if fault == "empty":
        which = draw(st.sampled_from(["n", "p", "q"]))
        n, p, q = (0 if which == "n" else n), (0 if which == "p" else p), (0 if which == "q" else q)
    spec.update(n=n, p=p, q=q)
    spec["data"] = draw(
        st.sampled_from(["constrained", "constrained", "random", "ts_only", "ns_only", "zero_rows"])
    )
    spec["true_rank"] = draw(st.integers(0, q))
    spec["seed"] = draw(st.integers(0, 2**32 - 1))
    spec["x_form"] = draw(
        st.sampled_from(["plain", "plain", "constant", "constant_column", "duplicates", "grid", "tiny_noise"])
    )
    spec["dtype"] = draw(st.sampled_from([torch.float64, torch.float64, torch.float32]))
    # Magnitudes: mostly moderate, sometimes large or small but within range; "extreme": at
    # and past the edges of float64 (learnt or refused by name).
    if fault == "extreme":
        exps = st.integers(-330, 330)
    else:
        edge = 140 if spec["dtype"] == torch.float64 else 14
        exps = st.one_of(st.integers(-6, 6), st.integers(-6, 6), st.integers(-edge, edge))
    spec["x_exp"], spec["u_exp"] = draw(exps), draw(exps)
    values = SPECIALS if fault in ("nonfinite", "extreme") else [0.0, -0.0, 5e-324, 1e-300, 1.0e3]
    n_special = 2 if fault == "nonfinite" else draw(st.sampled_from([0, 0, 0, 1]))
    spec["specials"] = draw(
        st.lists(
            st.tuples(
                st.sampled_from(["X", "U"]), st.floats(0, 1, exclude_max=True), st.sampled_from(values)
            ),
            min_size=n_special,
            max_size=n_special,
        )
    )
    if fault == "nonfinite":
        spec["specials"][0] = (
            spec["specials"][0][0],
            spec["specials"][0][1],
            draw(st.sampled_from(SPECIALS[:3])),
        )
    spec["container"] = draw(st.sampled_from(["torch", "numpy"]))
    dts = list(TORCH_DTYPES) if spec["container"] == "torch" else NP_DTYPES
    dts = ["float64", "float64", "float64", "float32", *dts]
    spec["x_dtype"], spec["u_dtype"] = draw(st.sampled_from(dts)), draw(st.sampled_from(dts))
    spec["layout"] = draw(
        st.sampled_from(["contiguous", "contiguous", "transposed", "strided", "reversed", "broadcast"])
    )
    good_basis = st.integers(1, 6) if fault != "few_points" else st.integers(n + 1, n + 3)
    spec["ns_basis"], spec["constraint_basis"] = draw(good_basis), draw(good_basis)
    if fault == "bad_basis":
        spec[draw(st.sampled_from(["ns_basis", "constraint_basis"]))] = draw(
            st.sampled_from([0, -1, 2.5, True, "x", None])
        )
    if draw(st.integers(0, 9)) == 0 and fault is None:
        spec[draw(st.sampled_from(["ns_basis", "constraint_basis"]))] = "auto"
    spec["max_rank"] = draw(
        st.sampled_from([-1, 1.5, "2"] if fault == "bad_max_rank" else [None, None, 0, 1, 2, 5])
    )
    spec["uns"] = draw(
        st.sampled_from(
            ["wrong_shape", "nan", "list"] if fault == "bad_uns" else [None, None, None, "half_u"]
        )
    )
    spec["features"] = draw(
        st.sampled_from(
            ["wrong_q", "not_callable", "not_tensor"]
            if fault == "bad_features"
            else [None, None, None, "identity", "state", "one_row"]
        )
    )
    spec["groups"] = draw(
        st.sampled_from(["one", "float", "short"] if fault == "bad_groups" else [None, None, "two"])
    )
    spec["options"] = draw(
        st.fixed_dictionaries(
            {
                "solver": st.sampled_from(["lm", "lm", "lbfgs"]),
                "objective": st.sampled_from(["eq8", "eq8", "eq10"]),
                "row_model": st.sampled_from(["auto", "auto", "constant", "mixed", "rbf"]),
                "centres": st.sampled_from(["auto", "auto", "kmeans", "grid"]),
                "seed": st.integers(0, 1000),
            }
        )
    )
    if fault == "bad_option":
        k = draw(st.sampled_from(["solver", "objective", "row_model", "centres", "seed"]))
        spec["options"][k] = draw(st.sampled_from(["nope", 1.5, None]))
    spec["mismatch"] = draw(st.sampled_from(["rows", "batch", "ndim"])) if fault == "mismatch" else None
    spec["bad_type"] = (
        draw(st.sampled_from(["list", "tuple", "scalar", "str", "dict"])) if fault == "bad_type" else None
    )
    return spec


def _random_rows(rng, r: int, q: int) -> np.ndarray:
    """``r`` orthonormal rows in ``R^q``."""
    if r == 0:
        return np.zeros((0, q))
    Qm, _ = np.linalg.qr(rng.normal(size=(q, q)))
    return Qm[:, :r].T


def _problem(rng, spec: dict) -> tuple[np.ndarray, np.ndarray]:
    """``X (n, p)``, ``U (n, q)`` of one problem, float64."""
    n, p, q, r = spec["n"], spec["p"], spec["q"], min(spec["true_rank"], spec["q"])
    X = rng.uniform(-1, 1, size=(n, p))
    form = spec["x_form"]
    if form == "constant" and n:
        X[:] = X[0]
    elif form == "constant_column" and p:
        X[:, 0] = 0.5
    elif form == "duplicates" and n:
        X = X[rng.integers(0, max(1, n // 3), size=n)]
    elif form == "grid":
        X = np.round(X * 2) / 2
    elif form == "tiny_noise" and n:
        X = X[0] + 1e-13 * rng.normal(size=(n, p))
    if spec["data"] == "random" or q == 0 or p == 0:
        return X, rng.normal(size=(n, q))
    A = _random_rows(rng, r, q)
    b = rng.normal(size=(n, r))
    L = rng.normal(size=(p, q))
    pi = X @ L + rng.normal(size=q)
    Nm = np.eye(q) - A.T @ A
    u_ts, u_ns = b @ A, pi @ Nm
    if spec["data"] == "ts_only":
        return X, u_ts
    if spec["data"] == "ns_only":
        return X, u_ns
    U = u_ts + u_ns
    if spec["data"] == "zero_rows" and n:
        U[rng.integers(0, n, size=max(1, n // 4))] = 0
    return X, U


def _cast_np(A: np.ndarray, dtype: str) -> np.ndarray:
    if dtype == "bool":
        return A > 0
    if dtype.startswith(("int", "uint")):
        info = np.iinfo(dtype)
        lo, hi = float(info.min) / 2, float(info.max) / 2  # exactly representable, inside the range
        with np.errstate(invalid="ignore"):
            B = np.nan_to_num(np.rint(8 * A), nan=0.0, posinf=hi, neginf=lo)  # 8x: not all 0
        return np.clip(B, lo, hi).astype(dtype)
    with np.errstate(over="ignore"):
        return A.astype(dtype)


def _layout_np(A: np.ndarray, layout: str) -> np.ndarray:
    """The array in another memory layout, values unchanged."""
    if layout == "transposed":
        return np.asfortranarray(A)
    if layout == "strided":
        return np.repeat(A, 2, axis=-1)[..., ::2]
    if layout == "reversed":  # negative strides
        return np.flip(np.flip(A, -1).copy(), -1)
    if layout == "broadcast":  # read-only; zero strides when the rows are all equal
        if A.shape[-2] and np.array_equal(A, np.broadcast_to(A[..., :1, :], A.shape)):
            return np.broadcast_to(A[..., :1, :], A.shape)
        return np.broadcast_to(A, A.shape)
    return A


def _layout_torch(T: Tensor, layout: str) -> Tensor:
    if layout == "transposed":
        return T.transpose(-1, -2).contiguous().transpose(-1, -2)
    if layout == "strided":
        return T.repeat_interleave(2, dim=-1)[..., ::2]
    if layout == "reversed":
        return T.flip(-1).contiguous().flip(-1)  # a copy (torch has no negative strides)
    if layout == "broadcast" and T.shape[-2] and bool((T == T[..., :1, :]).all()):
        return T[..., :1, :].expand(T.shape)  # zero strides
    return T


def _to_container(A: np.ndarray, dtype: str, spec: dict):
    if spec["container"] == "numpy":
        return _layout_np(_cast_np(A, dtype), spec["layout"])
    td = TORCH_DTYPES[dtype]
    if td.is_floating_point:
        T = torch.from_numpy(np.ascontiguousarray(A, dtype=np.float64)).to(td)
    else:
        T = torch.from_numpy(np.ascontiguousarray(_cast_np(A, dtype)))
    return _layout_torch(T, spec["layout"])


def _materialise(spec: dict) -> tuple:
    """``(X, U, kwargs)`` of the call."""
    rng = np.random.default_rng(spec["seed"])
    probs = [_problem(rng, spec) for _ in range(spec["batch"] or 1)]
    X = np.stack([p[0] for p in probs]) if spec["batch"] else probs[0][0]
    U = np.stack([p[1] for p in probs]) if spec["batch"] else probs[0][1]
    with np.errstate(over="ignore", under="ignore", invalid="ignore"):
        X = X * np.power(10.0, spec["x_exp"])
        U = U * np.power(10.0, spec["u_exp"])
    for which, frac, val in spec["specials"]:
        A = X if which == "X" else U
        if A.size:
            A.reshape(-1)[int(frac * A.size)] = val
    kw = dict(FAST, **spec["options"])
    kw.update(ns_basis=spec["ns_basis"], constraint_basis=spec["constraint_basis"], dtype=spec["dtype"])
    if spec["max_rank"] is not None:
        kw["max_rank"] = spec["max_rank"]
    if spec["uns"] == "half_u":
        kw["null_space_component"] = _to_container(0.5 * U, "float64", spec)
    elif spec["uns"] == "wrong_shape":
        kw["null_space_component"] = _to_container(U[..., :1], "float64", spec)
    elif spec["uns"] == "nan":
        Un = U.copy()
        if Un.size:
            Un.reshape(-1)[0] = math.nan
        kw["null_space_component"] = _to_container(Un, "float64", spec)
    elif spec["uns"] == "list":
        kw["null_space_component"] = U.tolist()
    q = U.shape[-1]
    feats = spec["features"]
    if feats == "identity":
        kw["features"] = lambda Xf: torch.eye(q, dtype=Xf.dtype).expand(Xf.shape[0], q, q)
    elif feats == "state":

        def state_features(Xf, q=q):
            eye = torch.eye(q, dtype=Xf.dtype)
            return eye + 0.3 * torch.tanh(Xf[:, :1, None]) * eye.roll(1, 0)

        kw["features"] = state_features
    elif feats == "one_row":
        kw["features"] = lambda Xf: torch.ones(Xf.shape[0], 1, q, dtype=Xf.dtype)
    elif feats == "wrong_q":
        kw["features"] = lambda Xf: torch.ones(Xf.shape[0], 2, q + 1, dtype=Xf.dtype)
    elif feats == "not_callable":
        kw["features"] = np.ones((2, 2))
    elif feats == "not_tensor":
        kw["features"] = lambda Xf: np.ones((Xf.shape[0], 1, q))
    n = X.shape[-2]
    groups = {"two": np.arange(n) % 2, "one": np.zeros(n, dtype=int), "float": np.arange(n) / 2.0}
    groups["short"] = np.arange(max(n - 1, 0)) % 2
    if spec["groups"] is not None:
        kw["groups"] = groups[spec["groups"]]
    if spec["mismatch"] == "rows":
        U = U[..., : max(n - 1, 0), :] if n > 1 else np.concatenate([U, U], -2)
    elif spec["mismatch"] == "batch":
        U = np.stack([U, U]) if U.ndim == 2 else np.concatenate([U, U])
    elif spec["mismatch"] == "ndim":
        U = U[None]
    Xc = _to_container(X, spec["x_dtype"], spec)
    Uc = _to_container(U, spec["u_dtype"], spec)
    bad = spec["bad_type"]
    if bad is not None:
        Xc = {"list": X.tolist(), "tuple": tuple(map(tuple, X.reshape(-1, X.shape[-1]))), "scalar": 1.0,
              "str": "X.npz", "dict": {"X": X}}[bad]  # fmt: skip
    return Xc, Uc, kw


def _check_model(model, X_in, kw: dict, spec: dict) -> None:
    """A valid model: ranks in range; finite predictions of the right shapes at the training
    points and around them; a symmetric projection with eigenvalues in [0, 1] (idempotent for
    Alg. 2)."""
    assert isinstance(model, tc.LearnedConstraints)
    assert model.batched == (spec["batch"] is not None)
    q = spec["q"]
    cap = q if kw.get("max_rank") is None else min(q, kw["max_rank"])
    if "features" in kw:
        R = kw["features"](torch.zeros(1, max(spec["p"], 1), dtype=torch.float64)).shape[1]
        cap = min(cap, R)
    ranks = model.ranks
    assert bool(((ranks >= 0) & (ranks <= cap)).all()), (ranks, cap)
    # Evaluate at the training states (as the model's dtype sees them) and at points around.
    Xt = torch.as_tensor(np.array(X_in, dtype=np.float64) if isinstance(X_in, np.ndarray) else X_in.double())
    lo, hi = Xt.amin(-2, keepdim=True), Xt.amax(-2, keepdim=True)
    around = lo + (hi - lo + 1e-3 * (1 + Xt.abs().amax())) * (
        3 * torch.rand(Xt.shape, generator=torch.Generator().manual_seed(0), dtype=Xt.dtype) - 1
    )
    tol = 1e-6 if model.dtype == torch.float64 else 2e-3
    lead = Xt.shape[:-1]
    for Xe in (Xt, around):
        if float(Xe.abs().max()) > _max_abs(model.dtype):
            continue  # rejected by the input check (tested elsewhere)
        P = model.projection(Xe)
        A = model.constraint(Xe)
        assert P.shape == (*lead, q, q) and P.dtype == model.dtype
        assert A.shape[:-2] == lead and A.shape[-1] == q
        assert bool(torch.isfinite(P).all()) and bool(torch.isfinite(A).all())
        if "null_space_component" not in kw:
            ns = model.null_space_component(Xe)
            assert ns.shape == (*lead, q) and bool(torch.isfinite(ns).all())
        Pd = P.double()
        assert torch.allclose(Pd, Pd.transpose(-1, -2), atol=tol)
        ev = torch.linalg.eigvalsh(Pd)
        assert bool((ev > -tol).all()) and bool((ev < 1 + tol).all()), ev
        if "features" not in kw:
            assert torch.allclose(Pd @ Pd, Pd, atol=tol)
    eq10 = model.eq10
    assert eq10.shape[-1] >= 1


@_examples("learn")
@given(spec=learn_specs())
def test_learn_constraints_property(spec):
    """Any input gives a valid model or a TypeError/ValueError naming an argument; never
    another exception, a hang, or NaN in predictions."""
    X, U, kw = _materialise(spec)
    for name, A in (("X", X), ("U", U)):
        note(f"{name}: {type(A).__name__} {getattr(A, 'dtype', '')} {tuple(getattr(A, 'shape', ()))}")
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)  # e.g. torch's non-writable numpy warning
        with time_limit(EXAMPLE_SECONDS, "learn_constraints"):
            try:
                model = tc.learn_constraints(X, U, **kw)
            except (TypeError, ValueError) as e:
                msg = str(e)
                note(f"{type(e).__name__}: {msg}")
                named = ARGUMENTS.search(msg)
                event(f"refused: {type(e).__name__} naming {named and named.group(0)}")
                assert ARGUMENTS.search(msg), f"the message names no argument: {msg!r}"
                return
            event(f"model ({'batched' if model.batched else 'single'}, algorithm {model.algorithm})")
            _check_model(model, X, kw, spec)


# --------------------------------------------------------------------------- read_recording
CSV_HEADER_TOKENS = ["x0", "x1", "x2", "u0", "u1", "u2", "group", "x3", "u7", " x1 ", "X0", "u", "junk", ""]
CSV_CELLS = [
    "1",
    "-2.5",
    "0",
    "3e2",
    "nan",
    "NaN",
    "inf",
    "-inf",
    "1e400",
    "",
    " 4 ",
    "abc",
    "0x10",
    "1_0",
    "१",
]

float_dtypes = st.sampled_from(
    ["<f8", "<f4", "<f2", ">f8", "<i8", "<i4", "|u1", "|b1", "<c16", "<U3", "<M8[s]"]
)


def _npz_arrays(draw, valid: bool) -> dict:
    """Arrays for an ``.npz``: a consistent recording (``valid``) or any shapes and dtypes."""
    if valid:
        n = draw(st.integers(1, 6))
        p, q = draw(st.integers(1, 3)), draw(st.integers(1, 3))
        el = st.floats(-1e6, 1e6, allow_nan=False)
        out = {
            "X": draw(hnp.arrays("<f8", (n, p), elements=el)),
            "U": draw(hnp.arrays("<f8", (n, q), elements=el)),
        }
        if draw(st.booleans()):
            out["groups"] = draw(hnp.arrays("<i8", (n,), elements=st.integers(-5, 5)))
        for k in draw(st.sets(st.sampled_from(["N", "pi", "u_ns", "u_ts"]))):
            shape = (n, q, q) if k == "N" else (n, q)
            out[k] = draw(hnp.arrays("<f8", shape, elements=el))
        # occasionally spoil one array: a special value or another shape / dtype
        if draw(st.integers(0, 2)) == 0:
            k = draw(st.sampled_from(sorted(out)))
            spoil = draw(st.sampled_from(["nan", "inf", "shape", "dtype", "empty", "drop"]))
            A = out[k]
            if spoil in ("nan", "inf") and A.size:
                A = A.astype(np.float64)
                A.reshape(-1)[draw(st.integers(0, A.size - 1))] = math.nan if spoil == "nan" else math.inf
            elif spoil == "shape":
                A = A.reshape(-1)
            elif spoil == "dtype":
                A = A.astype(draw(st.sampled_from(["<c16", "<U8", "<f4", "|b1", "<i2"])))
            elif spoil == "empty":
                A = A[:0]
            elif spoil == "drop":
                del out[k]
                return out
            out[k] = A
        return out
    keys = draw(st.sets(st.sampled_from(["X", "U", "groups", "N", "pi", "u_ns", "u_ts", "junk"]), max_size=5))
    out = {}
    for k in keys:
        dt = draw(float_dtypes)
        shape = draw(hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=4))
        out[k] = draw(hnp.arrays(dt, shape))
    return out


@st.composite
def recording_files(draw) -> tuple[str, bytes]:
    """``(suffix, content)`` of a file for :func:`read_recording`."""
    kind = draw(
        st.sampled_from(
            ["npz", "npz_valid", "npz_valid", "npz_corrupt", "csv", "csv_valid", "csv_valid", "bytes"]
        )
    )
    if kind in ("npz", "npz_valid", "npz_corrupt"):
        arrays = _npz_arrays(draw, valid=kind != "npz")
        buf = io.BytesIO()
        if draw(st.booleans()):
            np.savez_compressed(buf, **arrays)
        else:
            np.savez(buf, **arrays)
        raw = bytearray(buf.getvalue())
        if kind == "npz_corrupt":
            for op in draw(
                st.lists(st.sampled_from(["flip", "truncate", "overwrite", "append"]), min_size=1, max_size=3)
            ):
                if not raw:
                    break
                if op == "flip":
                    raw[draw(st.integers(0, len(raw) - 1))] ^= 1 << draw(st.integers(0, 7))
                elif op == "truncate":
                    raw = raw[: draw(st.integers(0, len(raw) - 1))]
                elif op == "overwrite":
                    at = draw(st.integers(0, len(raw) - 1))
                    junk = draw(st.binary(min_size=1, max_size=16))
                    raw[at : at + len(junk)] = junk
                else:
                    raw += draw(st.binary(min_size=1, max_size=32))
        return ".npz", bytes(raw)
    if kind == "csv_valid":
        p, q = draw(st.integers(1, 3)), draw(st.integers(1, 3))
        header = [f"x{i}" for i in range(p)] + [f"u{i}" for i in range(q)]
        grouped = draw(st.booleans())
        if grouped:
            header.append("group")
        header = draw(st.permutations(header))
        n = draw(st.integers(0, 6))
        num = st.one_of(st.floats(-1e6, 1e6, allow_nan=False).map(repr), st.integers(-99, 99).map(str))
        rows = [[draw(num) for _ in header] for _ in range(n)]
        if grouped:
            g = header.index("group")
            for r in rows:
                r[g] = str(draw(st.integers(-3, 3)))
        if rows and draw(st.integers(0, 2)) == 0:  # spoil a cell or a row length
            r = draw(st.integers(0, n - 1))
            if draw(st.booleans()):
                rows[r][draw(st.integers(0, len(header) - 1))] = draw(st.sampled_from(CSV_CELLS))
            else:
                rows[r] = rows[r][:-1] if draw(st.booleans()) else rows[r] + ["1"]
        eol = draw(st.sampled_from(["\n", "\r\n"]))
        text = eol.join(",".join(r) for r in [header, *rows]) + draw(st.sampled_from(["", eol, eol * 3]))
        return ".csv", text.encode()
    if kind == "csv":
        header = draw(st.lists(st.sampled_from(CSV_HEADER_TOKENS), max_size=6))
        cell = st.one_of(st.sampled_from(CSV_CELLS), st.floats().map(repr), st.text(max_size=4))
        rows = draw(st.lists(st.lists(cell, max_size=7), max_size=5))
        text = "\n".join(",".join(r) for r in [header, *rows])
        raw = text.encode("utf-8", "surrogatepass")
        if draw(st.integers(0, 4)) == 0:
            raw = draw(st.sampled_from([b"\xef\xbb\xbf", b"\xff\xfe", b"\x00"])) + raw
        return ".csv", raw
    return draw(st.sampled_from([".npz", ".csv", ".txt", ".NPZ", ""])), draw(st.binary(max_size=200))


def _check_recording(rec, path: Path, content: bytes, suffix: str) -> None:
    assert isinstance(rec, tc.io.Recording)
    X, U = rec.X, rec.U
    assert X.dtype == np.float64 and U.dtype == np.float64
    assert X.ndim == 2 and U.ndim == 2 and X.shape[0] == U.shape[0] >= 1
    assert X.shape[1] >= 1 and U.shape[1] >= 1
    assert np.isfinite(X).all() and np.isfinite(U).all()
    N, Q = U.shape
    if rec.groups is not None:
        assert rec.groups.shape == (N,) and rec.groups.dtype == np.int64
    for k, A in rec.truth.items():
        assert A.shape == ((N, Q, Q) if k == "N" else (N, Q)) and np.isfinite(A).all(), k
    if suffix.lower() == ".npz":
        with np.load(io.BytesIO(content), allow_pickle=False) as f:
            assert np.array_equal(X, np.asarray(f["X"]).astype(np.float64))
            if rec.groups is not None:
                assert np.array_equal(
                    rec.groups.astype(np.float64), np.asarray(f["groups"]).astype(np.float64)
                )
    # A recording that reads is one that learn_constraints accepts (or rejects by name).
    try:
        with time_limit(EXAMPLE_SECONDS, "learn_constraints"):
            if X.shape[0] >= 2 and np.abs(U).sum() > 0:
                tc.learn_constraints(X, U, ns_basis=2, constraint_basis=1, max_iter=3, select_iter=2)
    except (TypeError, ValueError) as e:
        assert ARGUMENTS.search(str(e)), str(e)


@_examples("read")
@given(file=recording_files())
def test_read_recording_property(file):
    """Any file gives a checked Recording or a ValueError naming the file; nothing else."""
    suffix, content = file
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / f"rec{suffix}"
        path.write_bytes(content)
        with warnings.catch_warnings():
            warnings.simplefilter("error", RuntimeWarning)  # e.g. casts that lose labels
            with time_limit(EXAMPLE_SECONDS, "read_recording"):
                try:
                    rec = tc.read_recording(path)
                except ValueError as e:
                    event("refused: ValueError")
                    assert str(path) in str(e), f"the message names no file: {e}"
                    assert len(str(e)) < 2000, "the message is not one short line"
                    return
        event("recording")
        _check_recording(rec, path, content, suffix)


# --------------------------------------------------------------------------- load: mutated files
@pytest.fixture(scope="module")
def small_model():
    d = toy.generate("linear", 40, seed=6)[0]
    return d, tc.learn_constraints(d.X, d.U, ns_basis=4, constraint_basis=4, **FAST)


_foreign = st.recursive(
    st.one_of(
        st.none(), st.booleans(), st.integers(-5, 5), st.floats(), st.text(max_size=6),
        hnp.arrays(
            st.sampled_from(["<f8", "<f4", "<i8", "|b1"]), hnp.array_shapes(max_dims=3, max_side=3)
        ).map(torch.from_numpy),
    ),
    lambda c: st.one_of(st.lists(c, max_size=3), st.dictionaries(st.text(max_size=6), c, max_size=3)),
    max_leaves=8,
)  # fmt: skip


@_examples("load")
@given(kind=st.sampled_from(["truncated", "bytes", "foreign"]), data=st.data())
def test_load_truncated_random_or_foreign_file_property(small_model, kind, data):
    """A model file cut at any length, random bytes, or a torch file of any other object (here
    nested lists, dicts and tensors without the model header): ``load`` raises ValueError
    naming the file. (Files *with* the header but corrupted contents:
    test_load_mutated_model_file_property and test_load_bit_flips.)"""
    _, model = small_model
    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / "m.pt"
        if kind == "truncated":
            model.save(p)
            raw = p.read_bytes()
            p.write_bytes(raw[: data.draw(st.integers(0, len(raw) - 1), label="length")])
        elif kind == "bytes":
            p.write_bytes(data.draw(st.binary(max_size=300), label="content"))
        else:
            torch.save(data.draw(_foreign, label="object"), p)
        event(kind)
        with pytest.raises(ValueError) as e:
            tc.load(p)
        assert str(p) in str(e.value)


_STATE_PATHS = [
    ("format",), ("version",), ("config",), ("batched",), ("has_features",), ("ns",),
    ("ns", "centres"), ("ns", "width"), ("ns", "weight"), ("ns", "scale"), ("cm",),
    ("cm", "centres"), ("cm", "width"), ("cm", "weights"), ("cm", "active"), ("cm", "row_dim"),
    ("eq10",), ("ns_cost",),
]  # fmt: skip

_replacements = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-3, 5),
    st.floats(allow_nan=True),
    st.text(max_size=8),
    st.lists(st.integers(0, 3), max_size=3),
    st.dictionaries(st.sampled_from(["a", "centres"]), st.integers(0, 2), max_size=2),
    hnp.arrays(
        st.sampled_from(["<f8", "<f4", "<i8", "|b1"]), hnp.array_shapes(min_dims=0, max_dims=4, max_side=5)
    ).map(torch.from_numpy),
)


@settings(_examples("mutate"), phases=[Phase.explicit, Phase.generate])
@given(where=st.sampled_from(_STATE_PATHS), value=_replacements, delete=st.booleans())
@example(where=("batched",), value=True, delete=False)  # found by the long profile
def test_load_mutated_model_file_property(small_model, where, value, delete):
    """A model file (right header) with one field changed or deleted: ``load`` should raise
    ValueError naming the file, or give a model whose predictions work (right shapes, finite).
    A flipped ``batched`` flag gives another valid model, a batch of one, which takes
    ``(1, N, P)`` states (files written by ``save`` carry the checksum: refused on load)."""
    d, model = small_model
    state = model.state()
    node = state
    for k in where[:-1]:
        node = node[k]
    if delete:
        del node[where[-1]]
    else:
        node[where[-1]] = value
    from torch_constraints.fileformat import _digest

    state["sha256"] = _digest(state)  # a valid checksum: exercise the checks behind it
    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / "m.pt"
        torch.save(state, p)
        try:
            loaded = tc.load(p)
        except ValueError as e:
            assert str(p) in str(e), str(e)
            return
        X = d.X[None] if loaded.batched else d.X
        P = loaded.projection(X)
        assert P.shape == (*X.shape[:-1], 2, 2) and bool(torch.isfinite(P).all())
        if loaded.null_space_model is not None:
            assert bool(torch.isfinite(loaded.null_space_component(X)).all())


# --------------------------------------------------------------------------- edge cases
def test_rejects_magnitudes_whose_squares_overflow():
    """Values so large that squared norms overflow are refused by name (float64 and float32),
    for learning and for predictions; the limit is ``sqrt(finfo.max) / 1e4``."""
    d = toy.generate("linear", 30, seed=2)[0]
    for dt, big in ((torch.float64, 1e200), (torch.float32, 1e18)):
        with pytest.raises(ValueError, match=r"\bX\b.*rescale X"):
            tc.learn_constraints(d.X * big, d.U, dtype=dt, ns_basis=4, constraint_basis=4, **FAST)
        with pytest.raises(ValueError, match=r"\bU\b"):
            tc.learn_constraints(d.X, d.U * big, dtype=dt, ns_basis=4, constraint_basis=4, **FAST)
        m = tc.learn_constraints(d.X, d.U, dtype=dt, ns_basis=4, constraint_basis=4, **FAST)
        with pytest.raises(ValueError, match=r"\bX\b"):
            m.projection(d.X * big)
    assert 1e150 < _max_abs(torch.float64) < 1e151 and 1e15 < _max_abs(torch.float32) < 1e16
    # float64 input beyond float32's range: named, not "NaN or Inf"
    with pytest.raises(ValueError, match=r"\bU\b.*range of torch.float32"):
        tc.learn_constraints(d.X, d.U * 1e39, dtype=torch.float32)


def test_unusual_array_types():
    """Integer, bool, float16, bfloat16, long double, big-endian, read-only, negative-stride,
    broadcast and masked arrays are converted; sparse, nested, quantized and meta tensors and
    masked entries are refused by name."""
    d = toy.generate("linear", 30, seed=2)[0]
    Xn, Un = d.X.numpy(), d.U.numpy()
    kw = dict(ns_basis=4, constraint_basis=4, **FAST)
    ref = tc.learn_constraints(Xn, Un, **kw).projection(d.X)
    ro = Xn.copy()
    ro.flags.writeable = False
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for X in (
            Xn.astype(np.longdouble),
            Xn.astype(">f8"),
            ro,
            np.flip(np.flip(Xn, 0).copy(), 0),
            np.ma.masked_array(Xn, mask=np.zeros_like(Xn, bool)),
        ):
            assert torch.equal(tc.learn_constraints(X, Un, **kw).projection(d.X), ref)
        for X in (Xn.astype(np.int64), Xn > 0, d.X.half(), d.X.bfloat16(), d.X.to(torch.uint8)):
            m = tc.learn_constraints(X, Un, **kw)
            assert bool(torch.isfinite(m.projection(d.X)).all())
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # nested tensors are a prototype, quantized ones deprecated
        bad = [
            (d.X.to_sparse(), TypeError),
            (torch.nested.nested_tensor([d.X, d.X]), TypeError),
            (torch.quantize_per_tensor(d.X.float(), 0.1, 0, torch.qint8), TypeError),
            (d.X.to("meta"), ValueError),
            (np.ma.masked_array(Xn, mask=np.eye(30, 2, dtype=bool)), ValueError),
            (np.array(1.0), ValueError),
        ]
        for X, err in bad:
            with pytest.raises(err, match=r"\bX\b"):
                tc.learn_constraints(X, Un, **kw)
    with pytest.raises(ValueError, match=r"got \(\)"):  # 0-d stays 0-d in the message
        tc.learn_constraints(np.array(1.0), Un, **kw)


def test_fewer_points_than_basis_and_two_points():
    """More RBFs than points is refused by name; two or five points give a valid model (one
    point: test_single_point_step1)."""
    d = toy.generate("linear", 5, seed=2)[0]
    with pytest.raises(ValueError, match="ns_basis"):
        tc.learn_constraints(d.X, d.U, ns_basis=6, constraint_basis=1)
    with pytest.raises(ValueError, match="constraint_basis"):
        tc.learn_constraints(d.X, d.U, ns_basis=2, constraint_basis=6)
    for n in (2, 5):
        for cb in (1, 2):
            m = tc.learn_constraints(d.X[:n], d.U[:n], ns_basis=2, constraint_basis=cb, **FAST)
            assert 0 <= m.rank <= 2
            assert bool(torch.isfinite(m.projection(d.X)).all())
            assert bool(torch.isfinite(m.null_space_component(d.X)).all())


def _arm_data(n, seed, q0, spread, task="joint_speed", arm=None):
    """i.i.d. states ``q = q0 + U(-spread, spread)^3`` of the planar arm, selection (x, z), and
    ``u = A^+ b + N pi`` (``pi = -q``). ``task="joint_speed"``: ``b = A v`` with a random joint
    velocity ``v`` (|v| ~ 0.5, so ``u_ts = A^+ A v`` stays bounded near the singularity);
    ``"task_space"``: ``b ~ N(0, 0.1^2)`` in task space (``u_ts = A^+ b`` grows like
    ``1/sigma_min(A)``)."""
    arm = arm or PlanarArm()
    g = torch.Generator().manual_seed(seed)
    q = torch.tensor(q0, dtype=torch.float64) + spread * (
        2 * torch.rand(n, 3, generator=g, dtype=torch.float64) - 1
    )
    A = arm.constraint(q, "xz")
    Ap = torch.linalg.pinv(A)
    Nm = torch.eye(3, dtype=q.dtype) - Ap @ A
    if task == "joint_speed":
        b = (A @ (0.3 * torch.randn(n, 3, 1, generator=g, dtype=q.dtype)))[..., 0]
    else:
        b = 0.1 * torch.randn(n, 2, generator=g, dtype=q.dtype)
    pi = -q
    u_ts = (Ap @ b[..., None])[..., 0]
    u_ns = (Nm @ pi[..., None])[..., 0]
    return dict(X=q, U=u_ts + u_ns, N=Nm, pi=pi, u_ns=u_ns, u_ts=u_ts, A=A)


def _projection_error(Nm, N_true):
    """Mean squared Frobenius distance of the projections (scale-free; 1 for a wrong 1-D null
    space, 0 for the right one)."""
    return float((Nm - N_true).square().sum((-1, -2)).mean())


def _check_projector(Nm, tol=1e-8):
    assert bool(torch.isfinite(Nm).all())
    assert torch.allclose(Nm, Nm.transpose(-1, -2), atol=tol)
    assert torch.allclose(Nm @ Nm, Nm, atol=tol)


@pytest.fixture(scope="module")
def arm():
    return PlanarArm()


@pytest.mark.parametrize("algorithm", [1, 2])
def test_arm_near_singularity(arm, algorithm):
    """The arm close to stretched out: q2, q3 in [0.002, 0.022] rad, cond(A) 170 to 990,
    bounded joint speeds. Both algorithms find rank 2 and the null space: mean
    ||N - N~||_F^2 below 1e-2 (measured 2.6e-4 Alg. 1, 6.3e-4 Alg. 2, against 1e-13 / 3e-12
    for the same spread far from the singularity, q = (0.3, 1.5, 0.5))."""
    tr = _arm_data(150, 1, (0.3, 0.012, 0.012), 0.01, arm=arm)
    te = _arm_data(150, 2, (0.3, 0.012, 0.012), 0.01, arm=arm)
    sv = torch.linalg.svdvals(tr["A"])
    assert float((sv[:, 0] / sv[:, 1]).max()) > 500  # near-singular indeed
    kw = dict(centres="kmeans")
    if algorithm == 1:
        kw["features"] = lambda X: arm.task(X)[1]  # candidate rows: the task Jacobian (x, z, psi)
    with time_limit(120, "learn_constraints"):
        m = tc.learn_constraints(tr["X"], tr["U"], **kw)
    Nm = m.projection(te["X"])
    # Alg. 1's projection uses a shifted pseudo-inverse (shift 1e-10 tr(A A^T), objectives.
    # row_space_projector): its eigenvalues are off by ~1e-10 cond(A~)^2, measured 1.2e-5 here.
    _check_projector(Nm, 1e-4 if algorithm == 1 else 1e-8)
    assert m.rank == 2
    assert _projection_error(Nm, te["N"]) < 1e-2
    assert bool(torch.isfinite(m.null_space_component(te["X"])).all())


def test_arm_at_singularity(arm):
    """The arm exactly stretched out (q2 = q3 = 0): A = (J_x; J_z) has rank 1. The data do not
    tell rank 1 from 2 (u_ns = N pi spans one direction of the 2-D null space at each point),
    so either rank is right if it explains the data: NPPE and NPOE below 1e-3 (measured
    7.8e-5 Alg. 2, 2e-7 Alg. 1)."""

    def data(seed):
        d = _arm_data(120, seed, (0.3, 0.0, 0.0), 0.0, arm=arm)
        g = torch.Generator().manual_seed(seed + 10)
        q = torch.zeros(120, 3, dtype=torch.float64)
        q[:, 0] = 0.6 * torch.rand(120, generator=g, dtype=torch.float64)
        A = arm.constraint(q, "xz")
        assert int(torch.linalg.matrix_rank(A).max()) == 1
        Ap = torch.linalg.pinv(A)
        Nm = torch.eye(3, dtype=q.dtype) - Ap @ A
        b = 0.1 * torch.randn(120, 2, generator=g, dtype=q.dtype)
        d.update(X=q, A=A, N=Nm, pi=-q, u_ts=(Ap @ b[..., None])[..., 0], u_ns=(Nm @ -q[..., None])[..., 0])
        d["U"] = d["u_ts"] + d["u_ns"]
        return d

    tr, te = data(1), data(2)
    for kw in ({}, {"features": lambda X: arm.task(X)[1]}):
        m = tc.learn_constraints(tr["X"], tr["U"], centres="kmeans", **kw)
        Nm = m.projection(te["X"])
        _check_projector(Nm, 1e-6)
        assert m.rank in (1, 2)
        assert float(nppe(te["N"], Nm, te["pi"], te["U"])) < 1e-3
        assert float(tc.npoe(Nm, te["u_ns"], te["u_ts"], te["U"])) < 1e-3


def _toy_with_zero_parts(seed, n=150):
    """Limit-cycle toy data (constant constraint a) where ``u_ns ~ 0`` or ``u_ts = 0``:
    30 % of the states lie within 0.05 of the origin, where ``pi`` (smooth) vanishes, the
    first 5 exactly at it; ``b = 0`` (``u_ts = 0``) at half the points, picked at random
    (``b`` is arbitrary per point); so ``u = 0`` at some points."""
    d = toy.generate("limit_cycle", n, seed=seed)[0]
    g = torch.Generator().manual_seed(seed + 50)
    k = int(0.3 * n)
    r = 0.05 * torch.rand(k, generator=g, dtype=torch.float64).sqrt()
    r[:5] = 0
    ph = 2 * math.pi * torch.rand(k, generator=g, dtype=torch.float64)
    X = d.X.clone()
    X[:k] = torch.stack([r * torch.cos(ph), r * torch.sin(ph)], -1)
    a = d.A[:, 0]
    b = 0.1 * (4 * torch.rand(n, generator=g, dtype=torch.float64) - 2 - (a * X).sum(-1))
    b = torch.where(torch.rand(n, generator=g) < 0.5, 0.0, b)
    b[:5] = 0
    u_ts = a * b[:, None]
    u_ns = torch.einsum("nij,nj->ni", d.N, toy.toy_policy("limit_cycle", X))
    return X, u_ts + u_ns, u_ns, u_ts, d.theta


def test_points_with_zero_null_space_or_task_part():
    """Points where u_ns ~ 0 (pi vanishes smoothly), u_ts = 0 or u = 0: rank 1 and test NPPE
    below 1e-4 (measured ~1e-6; clean data 3.6e-9), finite u_ns everywhere."""
    X, U, u_ns, u_ts, theta = _toy_with_zero_parts(1)
    assert int((U.norm(dim=-1) == 0).sum()) >= 5
    assert float((u_ns.norm(dim=-1) < 0.05).float().mean()) >= 0.3
    assert float((u_ts.norm(dim=-1) == 0).float().mean()) >= 0.4
    te = toy.generate("limit_cycle", 200, seed=2, theta=theta)[0]
    m = tc.learn_constraints(X, U)
    assert m.rank == 1
    Nm = m.projection(te.X)
    _check_projector(Nm)
    assert float(nppe(te.N, Nm, te.pi, te.U)) < 1e-4
    ns = m.null_space_component(X)
    assert bool(torch.isfinite(ns).all())
    assert float(tc.nnce(u_ns, ns, U)) < 1e-3


def test_scale_invariance_mm():
    """X and U in mm (x 1000) instead of m: the same rank and test NPPE (tolerance: within a
    factor 2 or 1e-6 absolute; measured equal to 8 digits), and the same projections
    (atol 1e-6). Also X alone and U alone."""
    tr = toy.generate("limit_cycle", 150, seed=1)[0]
    te = toy.generate("limit_cycle", 200, seed=2, theta=tr.theta)[0]
    m = tc.learn_constraints(tr.X, tr.U)
    Nm = m.projection(te.X)
    e = float(nppe(te.N, Nm, te.pi, te.U))
    for sx, su in ((1000.0, 1000.0), (1000.0, 1.0), (1.0, 1000.0)):
        mm = tc.learn_constraints(tr.X * sx, tr.U * su)
        assert mm.rank == m.rank == 1
        Nmm = mm.projection(te.X * sx)
        e_mm = float(nppe(te.N, Nmm, te.pi, te.U))
        assert abs(e_mm - e) <= max(1e-6, e), (sx, su, e, e_mm)
        assert torch.allclose(Nmm, Nm, atol=1e-6)
        ns = mm.null_space_component(te.X * sx) / su
        assert torch.allclose(ns, m.null_space_component(te.X), atol=1e-5)


def test_float32_accuracy():
    """float32: the same rank as float64 and test NPPE at most 1e-3 above float64's.

    Measured (toy, 150 training / 200 test points, linear and limit-cycle policies, seeds
    0-9): the same rank in all 60 runs; NPPE excess over float64 at most 7.7e-6 at unit scale,
    2.1e-4 with X and U in mm (x 1000) and 3.1e-3 at x 1e8 (float32 round-off makes the fit
    depend on the scale). This test: limit cycle seeds 1 and 2 (the worst at unit scale and
    in mm), unit scale and mm."""
    for seed in (1, 2):
        tr = toy.generate("limit_cycle", 150, seed=seed)[0]
        te = toy.generate("limit_cycle", 200, seed=100 + seed, theta=tr.theta)[0]
        m64 = tc.learn_constraints(tr.X, tr.U)
        e64 = float(nppe(te.N, m64.projection(te.X), te.pi, te.U))
        for s in (1.0, 1000.0):
            m32 = tc.learn_constraints((tr.X * s).float(), (tr.U * s).float(), dtype=torch.float32)
            assert m32.dtype == torch.float32 and m32.rank == m64.rank == 1
            N32 = m32.projection(te.X * s)
            assert N32.dtype == torch.float32 and bool(torch.isfinite(N32).all())
            e32 = float(nppe(te.N, N32.double(), te.pi, te.U))
            assert e32 <= e64 + 1e-3, (seed, s, e32, e64)


# --------------------------------------------------------------------------- determinism
def _state_equal(a, b, where="state"):
    assert type(a) is type(b), where
    if isinstance(a, torch.Tensor):
        assert a.dtype == b.dtype and a.shape == b.shape and torch.equal(a, b), where
    elif isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for k in a:
            _state_equal(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, list):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _state_equal(x, y, f"{where}[{i}]")
    else:
        assert a == b, where


@pytest.mark.parametrize(
    "case",
    ["alg2", "alg1", "batched", "lbfgs", "auto_basis", "float32"],
)
def test_same_seed_bitwise_identical(case):
    """Two calls with the same seed give bitwise-identical models on the CPU: every tensor of
    ``state()`` and every prediction (constraint, projection, u_ns)."""
    d = toy.generate("limit_cycle", 60, trials=2 if case == "batched" else 1, seed=3)
    X, U = (d.X, d.U) if case == "batched" else (d.X[0], d.U[0])
    kw = dict(ns_basis=9, constraint_basis=4, seed=5, **FAST)
    if case == "alg1":
        kw["features"] = lambda Xf: (
            torch.eye(2, dtype=Xf.dtype) + 0.2 * Xf[:, :, None] * torch.ones(2, dtype=Xf.dtype)
        )
    elif case == "lbfgs":
        kw["solver"] = "lbfgs"
    elif case == "auto_basis":
        kw.update(ns_basis="auto", centres="kmeans")
    elif case == "float32":
        kw["dtype"] = torch.float32
    a, b = tc.learn_constraints(X, U, **kw), tc.learn_constraints(X, U, **kw)
    _state_equal(a.state(), b.state())
    Xe = X + 0.05
    for f in ("constraint", "projection", "null_space_component"):
        assert torch.equal(getattr(a, f)(Xe), getattr(b, f)(Xe)), f
    if case == "alg1":
        assert torch.equal(a.selection(Xe), b.selection(Xe))
    # and a different seed is a different computation (the seed is used)
    c = tc.learn_constraints(X, U, **dict(kw, seed=6))
    assert not all(
        torch.equal(x, y) for x, y in zip(a.state()["ns"].values(), c.state()["ns"].values(), strict=True)
    )


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_gpu_repeatability():
    """On a GPU two identical calls agree to round-off (not necessarily bitwise: CUDA
    reductions and cuSOLVER may order sums differently); the rank is the same."""
    d = toy.generate("limit_cycle", 150, seed=1)[0]
    a = tc.learn_constraints(d.X, d.U, device="cuda")
    b = tc.learn_constraints(d.X, d.U, device="cuda")
    assert a.rank == b.rank
    assert torch.allclose(a.projection(d.X), b.projection(d.X), atol=1e-8)


# --------------------------------------------------------------------------- model files
@pytest.mark.parametrize("version", [None, 0, "1", 1.0 + 1e-9, -1, 10**6])
def test_load_wrong_or_missing_format_version(tmp_path, small_model, version):
    """A file with another, a missing or a non-integer format version is refused, the message
    naming the version and the file (test_api covers version + 1)."""
    _, model = small_model
    state = model.state()
    if version is None:
        del state["version"]
    else:
        state["version"] = version
    p = tmp_path / "m.pt"
    torch.save(state, p)
    with pytest.raises(ValueError, match="version") as e:
        tc.load(p)
    assert str(p) in str(e.value)


def test_saved_file_carries_format_version(tmp_path, small_model):
    _, model = small_model
    p = tmp_path / "m.pt"
    model.save(p)
    raw = torch.load(p, weights_only=True)
    assert (
        raw["format"] == "torch_constraints.LearnedConstraints" and raw["version"] == tc.FORMAT_VERSION == 1
    )


def test_load_refuses_disallowed_objects(tmp_path, small_model):
    """Objects that weights_only unpickling does not allow (here a datetime and a numpy array)
    inside an otherwise valid model file: refused, nothing constructed."""
    import datetime

    _, model = small_model
    for bad in (datetime.datetime(2020, 1, 1), np.zeros(3)):
        state = model.state()
        state["eq10"] = bad
        p = tmp_path / "m.pt"
        torch.save(state, p)
        with pytest.raises(ValueError, match=re.escape(str(p))):
            tc.load(p)


# --------------------------------------------------------------- magnitudes, float32, L-BFGS
# Once known failures (strict xfails until fixed): lengths are measured in a power-of-two unit
# where squares would under- or overflow (basis.length_unit), far points get overflow-free
# softmax logits, L-BFGS returns its best finite iterate, the float32 ridge is above eps.


def test_power_of_two_rescale_is_exact():
    """X and U scaled by powers of two far outside [2^-40, 2^40]: the very same model
    (bitwise), since only exact power-of-two rescaling is used."""
    tr = toy.generate("limit_cycle", 80, seed=3)[0]
    ref = tc.learn_constraints(tr.X, tr.U, ns_basis=9, constraint_basis=9, **FAST)
    for sx, su in ((2.0**-600, 1.0), (2.0**300, 2.0**-900), (1.0, 2.0**450)):
        m = tc.learn_constraints(tr.X * sx, tr.U * su, ns_basis=9, constraint_basis=9, **FAST)
        assert m.rank == ref.rank
        assert torch.equal(m.projection(tr.X * sx), ref.projection(tr.X))
        assert torch.equal(m.null_space_component(tr.X * sx), ref.null_space_component(tr.X) * su)


def test_tiny_x_float32():
    tr = toy.generate("limit_cycle", 60, seed=1)[0]
    m = tc.learn_constraints(tr.X * 1e-30, tr.U, dtype=torch.float32, ns_basis=4, constraint_basis=4, **FAST)
    assert bool(torch.isfinite(m.projection(tr.X * 1e-30)).all())


def test_tiny_x_float64():
    tr = toy.generate("limit_cycle", 150, seed=1)[0]
    te = toy.generate("limit_cycle", 200, seed=2, theta=tr.theta)[0]
    m = tc.learn_constraints(tr.X * 1e-170, tr.U)
    assert m.rank == 1
    assert float(nppe(te.N, m.projection(te.X * 1e-170), te.pi, te.U)) < 1e-6


def test_tiny_u():
    tr = toy.generate("linear", 100, seed=1)[0]
    m = tc.learn_constraints(tr.X, tr.U * 1e-200)
    ref = tc.learn_constraints(tr.X, tr.U)
    assert m.rank == 1
    assert torch.allclose(m.projection(tr.X), ref.projection(tr.X), rtol=0, atol=1e-9)


def test_prediction_far_from_data():
    tr = toy.generate("linear", 60, seed=1)[0]
    m = tc.learn_constraints(tr.X * 1e-10, tr.U, ns_basis=4, constraint_basis=4, **FAST)
    Xf = torch.full((3, 2), 1e149, dtype=torch.float64)  # below the input limit 1.3e150
    assert bool(torch.isfinite(m.projection(Xf)).all())
    assert bool(torch.isfinite(m.null_space_component(Xf)).all())


def _near_singular_task_space(arm, algorithm):
    tr = _arm_data(150, 1, (0.3, 0.05, 0.05), 0.05, task="task_space", arm=arm)
    te = _arm_data(150, 2, (0.3, 0.05, 0.05), 0.05, task="task_space", arm=arm)
    kw = dict(centres="kmeans", null_space_component=tr["u_ns"])
    if algorithm == 1:
        kw["features"] = lambda X: arm.task(X)[1]
    m = tc.learn_constraints(tr["X"], tr["U"], **kw)
    return m, _projection_error(m.projection(te["X"]), te["N"])


def test_arm_near_singularity_task_space_b(arm):
    """Near-singular arm with task-space b (|u_ts| up to ~25, u_ns only ~0.1 % of the energy)
    and the true u_ns given, Alg. 1: rank 2 and the null space. The eq. (8) row of rank 1 is
    any direction of the row space and missed u_ts (eq. 10: 149.9 -> 149.9, rank 0) until a
    rejected row is retried by eq. (10) itself (Trainer._retry_first_row: 149.9 -> 0.033)."""
    m, err = _near_singular_task_space(arm, 1)
    assert m.rank == 2
    assert err < 0.1


# --------------------------------------------------------------------------- known failures
# strict: a fix makes the test pass, and then the xfail mark must go.


@pytest.mark.xfail(
    strict=True,
    reason="Alg. 2, same data: the row space turns fast near the singularity. Constant rows "
    "(chosen): the retried first row 149.9 -> 7.0, the eq. (8) second row misses u_ts again "
    "(7.0 -> 7.01), rank 1; RBF rows 0.30 -> 0.27, above the 0.085 of the full-rank constraint "
    "(N = 0, eq. 10 = sum ||u_ns||^2), rank 3",
)
def test_arm_near_singularity_task_space_b_alg2_known(arm):
    m, err = _near_singular_task_space(arm, 2)
    assert m.rank == 2
    assert err < 0.1


def test_ns_basis_1_single_action():
    g = torch.Generator().manual_seed(0)
    X = torch.rand(20, 2, generator=g, dtype=torch.float64)
    U = 1 + 0.1 * torch.rand(20, 1, generator=g, dtype=torch.float64)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        m = tc.learn_constraints(X, U, ns_basis=1, constraint_basis=1)
    assert bool(torch.isfinite(m.null_space_component(X)).all())


@pytest.mark.parametrize("q, dtype", [(2, torch.float64), (3, torch.float64), (2, torch.float32)])
def test_single_point_step1(q, dtype):
    X = torch.tensor([[0.3]], dtype=torch.float64)
    U = torch.randn(1, q, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    try:
        m = tc.learn_constraints(X, U, ns_basis=1, constraint_basis=1, dtype=dtype)
    except (TypeError, ValueError) as e:  # refusing one point by name would be right too
        assert ARGUMENTS.search(str(e))
        return
    assert bool(torch.isfinite(m.null_space_component(X)).all())
    assert bool(torch.isfinite(m.projection(X)).all())


@pytest.mark.parametrize("case", ["toy_limit_cycle", "random_q3"])
def test_lbfgs_float32(case):
    if case == "toy_limit_cycle":
        d = toy.generate("limit_cycle", 20, seed=1)[0]
        X, U, kw = d.X, d.U, dict(ns_basis=16)
    else:
        g = np.random.default_rng(0)
        X, U, kw = g.uniform(-1, 1, (20, 1)), g.normal(size=(20, 3)), dict(ns_basis=2, constraint_basis=2)
    m = tc.learn_constraints(X, U, dtype=torch.float32, solver="lbfgs", **kw)
    assert bool(torch.isfinite(m.null_space_component(X)).all())
    assert bool(torch.isfinite(m.projection(X)).all())


@pytest.mark.parametrize("form", ["constant", "duplicates"])
def test_float32_fewer_distinct_states_than_rbfs(form):
    g = np.random.default_rng(0)
    X = (
        np.tile(g.uniform(-1, 1, (1, 2)), (30, 1))
        if form == "constant"
        else g.uniform(-1, 1, (3, 2))[np.arange(30) % 3]
    )
    U = g.normal(size=(30, 2))
    m = tc.learn_constraints(X, U, ns_basis=4, constraint_basis=2, centres="kmeans", dtype=torch.float32)
    assert bool(torch.isfinite(m.null_space_component(X)).all())


def _npz_bytes(**arrays) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def _npy(shape, data: bytes, dtype="<f8") -> bytes:
    b = io.BytesIO()
    np.lib.format.write_array_header_1_0(b, {"descr": dtype, "fortran_order": False, "shape": shape})
    return b.getvalue() + data


def test_npz_corrupt_deflate(tmp_path):
    p = tmp_path / "r.npz"
    with zipfile.ZipFile(p, "w", compression=zipfile.ZIP_DEFLATED) as z:
        z.writestr("X.npy", _npy((10, 2), np.ones(20).tobytes()))
        z.writestr("U.npy", _npy((10, 2), np.ones(20).tobytes()))
    raw = bytearray(p.read_bytes())
    info = zipfile.ZipFile(p).getinfo("X.npy")
    name_len, extra_len = struct.unpack("<HH", raw[info.header_offset + 26 : info.header_offset + 30])
    start = info.header_offset + 30 + name_len + extra_len
    raw[start] = 0x07  # first deflate block: BFINAL=1, BTYPE=11 (reserved): "invalid block type"
    p.write_bytes(bytes(raw))
    with pytest.raises(ValueError, match=re.escape(str(p))):
        tc.read_recording(p)


@pytest.mark.parametrize("field", ["method", "encrypted"])
def test_npz_zip_flags(tmp_path, field):
    raw = bytearray(_npz_bytes(X=np.ones((4, 2)), U=np.ones((4, 2))))
    i = raw.find(b"PK\x01\x02")
    while i >= 0:
        if field == "method":
            raw[i + 10 : i + 12] = struct.pack("<H", 99)
        else:
            raw[i + 8] |= 1
        i = raw.find(b"PK\x01\x02", i + 4)
    p = tmp_path / "r.npz"
    p.write_bytes(bytes(raw))
    with pytest.raises(ValueError, match=re.escape(str(p))):
        tc.read_recording(p)


def test_npz_huge_header_shape(tmp_path):
    p = tmp_path / "r.npz"
    with zipfile.ZipFile(p, "w") as z:
        z.writestr("X.npy", _npy((10**13, 2), np.ones(20).tobytes()))
        z.writestr("U.npy", _npy((10, 2), np.ones(20).tobytes()))
    with pytest.raises(ValueError, match=re.escape(str(p))):
        tc.read_recording(p)


def test_csv_huge_column_index(tmp_path):
    p = tmp_path / "r.csv"
    p.write_text("x0,u0,x1000000\n1,2,3\n")
    with pytest.raises(ValueError, match=re.escape(str(p))) as e:
        tc.read_recording(p)
    assert len(str(e.value)) < 2000


@pytest.mark.parametrize("suffix", [".npz", ".csv"])
def test_groups_out_of_int64_range(tmp_path, suffix):
    p = tmp_path / f"r{suffix}"
    X, U, g = np.ones((3, 1)), np.arange(3.0)[:, None], np.array([1e300, 1.0, 2.0])
    if suffix == ".npz":
        np.savez(p, X=X, U=U, groups=g)
    else:
        p.write_text("x0,u0,group\n1,0,1e300\n1,1,1\n1,2,2\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        with pytest.raises(ValueError, match="groups"):
            tc.read_recording(p)


def test_load_bit_flips(tmp_path, small_model):
    d, model = small_model
    p = tmp_path / "m.pt"
    model.save(p)
    raw = p.read_bytes()
    ref = model.projection(d.X)
    rng = np.random.default_rng(1)
    bad = []
    for _ in range(200):
        b = bytearray(raw)
        at = int(rng.integers(len(b)))
        b[at] ^= 1 << int(rng.integers(8))
        q = tmp_path / "f.pt"
        q.write_bytes(bytes(b))
        try:
            same = torch.equal(tc.load(q).projection(d.X), ref)
        except ValueError as e:
            same = str(q) in str(e)  # refused, naming the file: fine
        if not same:
            bad.append(at)
    assert not bad, (
        f"{len(bad)} flips (at bytes {bad[:8]}...) loaded a different model or gave an unclear error"
    )


def test_digest_of_odd_strides():
    """A size-1 dimension may carry any stride (a bit flip in a file's stride field did):
    the file digest hashes the values, as of a standard-layout copy, instead of failing."""
    from torch_constraints.fileformat import _digest

    odd = torch.as_strided(torch.arange(40, dtype=torch.float64), (1,), (33,))
    assert _digest({"w": odd}) == _digest({"w": torch.tensor([0.0], dtype=torch.float64)})
    assert _digest({"w": odd}) != _digest({"w": torch.tensor([1.0], dtype=torch.float64)})


def test_load_inconsistent_shapes(tmp_path, small_model):
    d, model = small_model
    state = model.state()
    state["ns"]["weight"] = torch.zeros(1, 7, 2, dtype=torch.float64)  # 4 RBFs in the basis
    p = tmp_path / "m.pt"
    torch.save(state, p)
    try:
        m = tc.load(p)
    except ValueError:
        return
    m.null_space_component(d.X)
