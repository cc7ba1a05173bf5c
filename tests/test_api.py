"""Tests of the public API: model files (save/load, refusal of foreign and malicious files)
and the argument checks of :func:`torch_constraints.learn_constraints`."""

import builtins
import os
import pickle

import numpy as np
import pytest
import torch

import torch_constraints as tc
from torch_constraints.metrics import nppe
from torch_constraints.systems import toy

DT = torch.float64


@pytest.fixture(scope="module")
def data():
    train = toy.generate("linear", 100, seed=3)[0]
    test = toy.generate("linear", 60, seed=4, theta=train.theta)[0]
    return train, test


@pytest.fixture(scope="module")
def model(data):
    train, _ = data
    return tc.learn_constraints(train.X, train.U)


def _predictions(m, X):
    return m.projection(X), m.constraint(X), m.null_space_component(X)


# --------------------------------------------------------------------------- files
def test_save_load_round_trip(tmp_path, data, model):
    _, test = data
    p = tmp_path / "model.pt"
    model.save(p)
    loaded = tc.load(p)
    assert loaded.rank == model.rank == 1
    assert not loaded.batched
    assert loaded.config == model.config
    assert loaded.dtype == DT
    for a, b in zip(_predictions(loaded, test.X), _predictions(model, test.X), strict=True):
        assert torch.equal(a, b)
    assert torch.allclose(loaded.eq10, model.eq10, equal_nan=True)
    # Saving again over the same path works (atomic replace) and leaves no temporary files.
    loaded.save(p)
    assert sorted(os.listdir(tmp_path)) == ["model.pt"]
    assert torch.equal(tc.load(str(p)).projection(test.X), model.projection(test.X))


def test_save_load_batched_and_precomputed(tmp_path):
    train = toy.generate("linear", 80, trials=2, seed=5)
    m = tc.learn_constraints(train.X, train.U, null_space_component=train.u_ns)
    p = tmp_path / "batched.pt"
    m.save(p)
    loaded = tc.load(p)
    assert loaded.batched and loaded.ranks.tolist() == m.ranks.tolist() == [1, 1]
    assert torch.equal(loaded.projection(train.X), m.projection(train.X))
    assert torch.equal(loaded[1].projection(train.X[1]), m[1].projection(train.X[1]))
    with pytest.raises(RuntimeError):
        loaded.null_space_component(train.X)


def test_interrupted_save_keeps_earlier_file(tmp_path, data, model, monkeypatch):
    _, test = data
    p = tmp_path / "model.pt"
    model.save(p)
    before = p.read_bytes()

    def boom(obj, f, *a, **k):
        f.write(b"partial")
        raise KeyboardInterrupt

    monkeypatch.setattr(torch, "save", boom)
    with pytest.raises(KeyboardInterrupt):
        model.save(p)
    monkeypatch.undo()
    assert p.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ["model.pt"]
    assert torch.equal(tc.load(p).projection(test.X), model.projection(test.X))


def test_load_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError):
        tc.load(tmp_path / "nope.pt")


def test_load_truncated_file(tmp_path, model):
    p = tmp_path / "model.pt"
    model.save(p)
    raw = p.read_bytes()
    for n in (len(raw) // 2, 100, 0):
        q = tmp_path / f"cut{n}.pt"
        q.write_bytes(raw[:n])
        with pytest.raises(ValueError):
            tc.load(q)


def test_load_random_bytes(tmp_path):
    rng = np.random.default_rng(0)
    p = tmp_path / "random.pt"
    p.write_bytes(rng.integers(0, 256, 4096, dtype=np.uint8).tobytes())
    with pytest.raises(ValueError):
        tc.load(p)


def test_load_foreign_torch_files(tmp_path, model):
    p = tmp_path / "foreign.pt"
    torch.save({"a": 1}, p)
    with pytest.raises(ValueError):
        tc.load(p)
    torch.save(torch.zeros(3), p)
    with pytest.raises(ValueError):
        tc.load(p)
    # The right format name but another version.
    state = model.state()
    state["version"] = tc.FORMAT_VERSION + 1
    torch.save(state, p)
    with pytest.raises(ValueError, match="version"):
        tc.load(p)
    # The right header but missing parts.
    state = model.state()
    del state["cm"]
    torch.save(state, p)
    with pytest.raises(ValueError):
        tc.load(p)


_MARKER_ATTR = "_torch_constraints_test_payload_ran"


class _SetFlag:
    """Unpickling this would set a flag on :mod:`builtins`."""

    def __reduce__(self):
        return (exec, (f"import builtins; builtins.{_MARKER_ATTR} = True",))


class _Shell:
    """Unpickling this would run a shell command creating a file."""

    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return (os.system, (f"touch '{self.path}'",))


@pytest.mark.parametrize("writer", ["pickle", "torch.save"])
@pytest.mark.parametrize("wrap", ["bare", "inside_model_state"])
def test_malicious_pickle_is_refused_and_never_runs(tmp_path, model, writer, wrap):
    marker = tmp_path / "payload_ran"
    if hasattr(builtins, _MARKER_ATTR):
        delattr(builtins, _MARKER_ATTR)
    payload = [_SetFlag(), _Shell(marker)]
    if wrap == "bare":
        obj = payload
    else:  # a file that looks like a model, with the payload inside
        obj = model.state()
        obj["cm"] = dict(obj["cm"], centres=payload)
    p = tmp_path / "evil.pt"
    if writer == "pickle":
        with open(p, "wb") as f:
            pickle.dump(obj, f)
    else:
        torch.save(obj, p)
    try:
        with pytest.raises(ValueError):
            tc.load(p)
        assert not hasattr(builtins, _MARKER_ATTR)
        assert not marker.exists()
    finally:
        if hasattr(builtins, _MARKER_ATTR):
            delattr(builtins, _MARKER_ATTR)


# --------------------------------------------------------------------------- argument checks
@pytest.fixture(scope="module")
def xu():
    d = toy.generate("linear", 40, seed=6)[0]
    return d.X, d.U


def test_wrong_type(xu):
    X, U = xu
    with pytest.raises(TypeError, match=r"\bX\b"):
        tc.learn_constraints(X.tolist(), U)
    with pytest.raises(TypeError, match=r"\bU\b"):
        tc.learn_constraints(X, U.tolist())
    with pytest.raises(TypeError, match=r"\bX\b"):
        tc.learn_constraints(X.to(torch.complex128), U)
    with pytest.raises(TypeError, match=r"\bU\b"):
        tc.learn_constraints(X, np.array([["a", "b"]] * 40))
    with pytest.raises(TypeError, match="seed"):
        tc.learn_constraints(X, U, seed=1.5)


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


@pytest.mark.parametrize("kw", ["centres", "objective", "solver", "row_model"])
def test_unknown_keyword_values(xu, kw):
    X, U = xu
    with pytest.raises(ValueError, match=kw) as e:
        tc.learn_constraints(X, U, **{kw: "foo"})
    assert "foo" in str(e.value)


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


def test_prediction_input_checks(model, data):
    _, test = data
    with pytest.raises(TypeError, match=r"\bX\b"):
        model.projection(test.X.tolist())
    with pytest.raises(ValueError, match=r"\bX\b"):
        model.projection(test.X[None])
    with pytest.raises(ValueError, match="P=2"):
        model.projection(torch.zeros(5, 3, dtype=DT))
    Xb = test.X.clone()
    Xb[0, 0] = float("nan")
    with pytest.raises(ValueError, match=r"\bX\b"):
        model.constraint(Xb)


# --------------------------------------------------------------------------- inputs
def test_numpy_inputs_give_the_same_model(data, model):
    train, test = data
    m_np = tc.learn_constraints(train.X.numpy(), train.U.numpy())
    assert m_np.rank == model.rank
    for a, b in zip(_predictions(m_np, test.X), _predictions(model, test.X), strict=True):
        assert torch.equal(a, b)
    # numpy inputs to the predictions too
    assert torch.equal(m_np.projection(test.X.numpy()), model.projection(test.X))


def test_float32(data):
    train, test = data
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


def test_to_changes_dtype(tmp_path, data, model):
    train, test = data
    m = tc.learn_constraints(train.X, train.U)
    ref = m.projection(test.X)
    m.to(dtype=torch.float32)
    assert m.dtype == torch.float32
    assert torch.allclose(m.projection(test.X).double(), ref, atol=1e-5)
    p = tmp_path / "f32.pt"
    m.save(p)
    assert tc.load(p).dtype == torch.float32
