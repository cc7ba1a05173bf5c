"""The input checks of the public API (torch_constraints.checks), through
:func:`torch_constraints.learn_constraints`: types, finite values, magnitudes, basis sizes."""

import warnings

import numpy as np
import pytest
import torch
from helpers import FAST

import torch_constraints as tc
from torch_constraints.checks import max_abs as _max_abs
from torch_constraints.systems import toy


def test_wrong_type(xu):
    X, U = xu
    with pytest.raises(TypeError, match=r"\bX\b"):
        tc.learn_constraints({"X": X}, U)  # lists are arrays (test_io), a dict is not
    with pytest.raises(TypeError, match=r"\bU\b"):
        tc.learn_constraints(X, "U.csv")
    with pytest.raises(TypeError, match=r"\bX\b"):
        tc.learn_constraints(X.to(torch.complex128), U)
    with pytest.raises(TypeError, match=r"\bU\b"):
        tc.learn_constraints(X, np.array([["a", "b"]] * 40))
    with pytest.raises(TypeError, match="seed"):
        tc.learn_constraints(X, U, seed=1.5)


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_non_finite(xu, bad):
    X, U = xu
    Xb = X.clone()
    Xb[7, 1] = bad
    with pytest.raises(ValueError, match=r"\bX\b"):
        tc.learn_constraints(Xb, U)
    Ub = U.clone()
    Ub[3, 0] = bad
    with pytest.raises(ValueError, match=r"\bU\b"):
        tc.learn_constraints(X, Ub)
    with pytest.raises(ValueError, match="null_space_component"):
        tc.learn_constraints(X, U, null_space_component=Ub)


def test_too_few_points_for_basis(xu):
    X, U = xu
    with pytest.raises(ValueError, match="ns_basis"):
        tc.learn_constraints(X[:10], U[:10])  # default ns_basis=16 > 10 points
    with pytest.raises(ValueError, match="constraint_basis"):
        tc.learn_constraints(X[:10], U[:10], ns_basis=4)  # constraint_basis=16 > 10
    with pytest.raises(ValueError, match="ns_basis"):
        tc.learn_constraints(X, U, ns_basis=0)
    with pytest.raises(ValueError, match="constraint_basis"):
        tc.learn_constraints(X, U, constraint_basis=-3)


def test_all_zero_u(xu):
    X, U = xu
    with pytest.raises(ValueError, match=r"\bU\b"):
        tc.learn_constraints(X, torch.zeros_like(U))
    # In a batch, the message names the problem.
    Ub = torch.stack([U, torch.zeros_like(U)])
    with pytest.raises(ValueError, match=r"\bU\b.*1"):
        tc.learn_constraints(torch.stack([X, X]), Ub)


# --------------------------------------------------------------------------- magnitudes, array types, sizes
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
