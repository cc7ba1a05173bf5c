"""The public model :class:`torch_constraints.LearnedConstraints` (torch_constraints.model): the
checks of prediction inputs, batches and indexing, dtype changes, predictions far from the data."""

import pytest
import torch
from helpers import FAST

import torch_constraints as tc
from torch_constraints.systems import toy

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


def test_prediction_far_from_data():
    tr = toy.generate("linear", 60, seed=1)[0]
    m = tc.learn_constraints(tr.X * 1e-10, tr.U, ns_basis=4, constraint_basis=4, **FAST)
    Xf = torch.full((3, 2), 1e149, dtype=torch.float64)  # below the input limit 1.3e150
    assert bool(torch.isfinite(m.projection(Xf)).all())
    assert bool(torch.isfinite(m.null_space_component(Xf)).all())
