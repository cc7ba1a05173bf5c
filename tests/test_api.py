"""The entry point :func:`torch_constraints.learn_constraints` (torch_constraints.api): its own
argument checks, the input types it converts, and a property test over any input."""

import pytest
import torch
from helpers import predictions

import torch_constraints as tc
from torch_constraints.metrics import nppe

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
