"""The entry point :func:`torch_constraints.learn_constraints` (torch_constraints.api): its own
argument checks, the input types it converts, and a property test over any input."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import torch
from helpers import ARGUMENTS, EXAMPLE_SECONDS, FAST, examples, predictions, time_limit
from hypothesis import event, given, note
from hypothesis import strategies as st
from torch import Tensor

import torch_constraints as tc
from torch_constraints.checks import max_abs as _max_abs
from torch_constraints.metrics import nppe
from torch_constraints.systems import toy
from torch_constraints.trainer import Trainer

DT = torch.float64


def test_wrong_ndim(xu):
    X, U = xu
    with pytest.raises(ValueError, match=r"\bX\b"):
        tc.learn_constraints(X[:, 0], U)
    with pytest.raises(ValueError, match=r"\bX\b"):
        tc.learn_constraints(X[None, None], U[None, None])
    with pytest.raises(ValueError, match=r"\bU\b"):
        tc.learn_constraints(X, U[None])


def test_mismatched_counts(xu):
    X, U = xu
    with pytest.raises(ValueError, match=r"\bU\b") as e:
        tc.learn_constraints(X, U[:35])
    assert "35" in str(e.value) and "40" in str(e.value)
    with pytest.raises(ValueError, match=r"\bU\b") as e:
        tc.learn_constraints(X[None].expand(3, -1, -1), U[None].expand(2, -1, -1))
    assert "3" in str(e.value) and "2" in str(e.value)


def test_transposed_inputs_are_named(xu):
    X, U = xu  # (40, 2) each
    with pytest.raises(ValueError, match=r"X of shape \(2, 40\) looks transposed .* pass X\.T"):
        tc.learn_constraints(X.T, U)
    with pytest.raises(ValueError, match=r"U of shape \(2, 40\) looks transposed .* pass U\.T"):
        tc.learn_constraints(X, U.T)
    with pytest.raises(ValueError, match=r"one row per point is expected .* pass X\.T, U\.T"):
        tc.learn_constraints(X.T, U.T)


def test_misspelled_keyword_names_the_nearest(xu):
    X, U = xu
    with pytest.raises(TypeError, match="'ns_bases': did you mean 'ns_basis'"):
        tc.learn_constraints(X, U, ns_bases=16)
    with pytest.raises(TypeError, match="'select_itr': did you mean 'select_iter'"):
        tc.learn_constraints(X, U, select_itr=3)  # a Trainer option
    with pytest.raises(TypeError, match="unexpected keyword argument 'zzz'"):
        tc.learn_constraints(X, U, zzz=1)


def test_other_bad_keywords(xu):
    X, U = xu
    with pytest.raises(ValueError, match="dtype"):
        tc.learn_constraints(X, U, dtype=torch.int32)
    with pytest.raises(ValueError, match="dtype"):
        tc.learn_constraints(X, U, dtype=torch.float16)
    with pytest.raises(ValueError, match="max_rank"):
        tc.learn_constraints(X, U, max_rank=-1)
    with pytest.raises(ValueError, match="null_space_component"):
        tc.learn_constraints(X, U, null_space_component=U[:, :1])
    with pytest.raises(TypeError, match="features"):
        tc.learn_constraints(X, U, features="not callable")
    for bad in (-1e-4, "foo", True, float("nan"), [1e-4]):
        with pytest.raises(ValueError, match="row_ridge"):
            tc.learn_constraints(X, U, row_ridge=bad)
    for bad in (0, 1.5, True, "2"):
        with pytest.raises(ValueError, match="select_keep"):
            tc.learn_constraints(X, U, select_keep=bad)


def test_numpy_inputs_give_the_same_model(linear_toy, linear_toy_model):
    train, test = linear_toy
    m_np = tc.learn_constraints(train.X.numpy(), train.U.numpy())
    assert m_np.rank == linear_toy_model.rank
    for a, b in zip(predictions(m_np, test.X), predictions(linear_toy_model, test.X), strict=True):
        assert torch.equal(a, b)
    # numpy inputs to the predictions too
    assert torch.equal(m_np.projection(test.X.numpy()), linear_toy_model.projection(test.X))


def test_float32(linear_toy):
    train, test = linear_toy
    m = tc.learn_constraints(train.X.float(), train.U.float(), dtype=torch.float32)
    assert m.rank == 1
    assert m.dtype == torch.float32
    Nm = m.projection(test.X)  # float64 input is converted
    assert Nm.dtype == torch.float32
    # float32 round-off: measured ~1e-7 NPPE; 1e-4 is the acceptance bar used for float64.
    assert float(nppe(test.N, Nm.double(), test.pi, test.U)) < 1e-4
    # float64 inputs with dtype=float32 are converted as well.
    m2 = tc.learn_constraints(train.X, train.U, dtype=torch.float32)
    assert m2.rank == 1 and m2.projection(test.X).dtype == torch.float32


def test_state_dependent_flag_is_checked():
    d = toy.generate("linear", 50, seed=0)[0]
    with pytest.raises(TypeError, match="state_dependent"):
        tc.learn_constraints(d.X, d.U, state_dependent="no")
    assert Trainer(constraint_basis=1).constraint_basis == 1


# --------------------------------------------------------------------------- properties: any input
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
    Xt = (
        torch.as_tensor(np.array(X_in, dtype=np.float64))
        if not isinstance(X_in, torch.Tensor)
        else X_in.double()
    )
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


@examples("learn")
@given(spec=learn_specs())
def test_learn_constraints_property(spec):
    """Any input gives a valid model or a TypeError/ValueError naming an argument; never
    another exception, a hang, or NaN in predictions."""
    X, U, kw = _materialise(spec)
    for name, A in (("X", X), ("U", U)):
        note(f"{name}: {type(A).__name__} {getattr(A, 'dtype', '')} {tuple(getattr(A, 'shape', ()))}")
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)  # e.g. torch's non-writable numpy warning
        warnings.simplefilter("ignore", tc.AmbiguousRankWarning)  # random data may not decide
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
