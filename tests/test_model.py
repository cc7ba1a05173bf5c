"""The public model :class:`torch_constraints.LearnedConstraints` (torch_constraints.model): the
checks of prediction inputs, batches and indexing, dtype changes, predictions far from the data."""

import pytest
import torch

import torch_constraints as tc

DT = torch.float64


def test_prediction_input_checks(linear_toy_model, linear_toy):
    _, test = linear_toy
    with pytest.raises(TypeError, match=r"\bX\b"):
        linear_toy_model.projection(test.X.tolist())
    with pytest.raises(ValueError, match=r"\bX\b"):
        linear_toy_model.projection(test.X[None])
    with pytest.raises(ValueError, match="P=2"):
        linear_toy_model.projection(torch.zeros(5, 3, dtype=DT))
    Xb = test.X.clone()
    Xb[0, 0] = float("nan")
    with pytest.raises(ValueError, match=r"\bX\b"):
        linear_toy_model.constraint(Xb)


def test_to_changes_dtype(tmp_path, linear_toy, linear_toy_model):
    train, test = linear_toy
    m = tc.learn_constraints(train.X, train.U)
    ref = m.projection(test.X)
    m.to(dtype=torch.float32)
    assert m.dtype == torch.float32
    assert torch.allclose(m.projection(test.X).double(), ref, atol=1e-5)
    p = tmp_path / "f32.pt"
    m.save(p)
    assert tc.load(p).dtype == torch.float32
