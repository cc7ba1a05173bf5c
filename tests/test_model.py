"""The public model :class:`torch_constraints.LearnedConstraints` (torch_constraints.model): the
checks of prediction inputs, batches and indexing, dtype changes, predictions far from the data."""

import pytest
import torch
from helpers import FAST

import torch_constraints as tc
from torch_constraints.metrics import nppe
from torch_constraints.systems import toy

DT = torch.float64


def test_prediction_input_checks(linear_toy_model, linear_toy):
    _, test = linear_toy
    with pytest.raises(TypeError, match=r"\bX\b"):
        linear_toy_model.projection({"X": test.X})  # lists are arrays; a dict is not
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


# --------------------------------------------------------------------------- batches
def test_batched_problems():
    train = toy.generate("linear", 120, trials=3, seed=31)
    test = toy.generate("linear", 80, trials=3, seed=32, theta=train.theta)
    model = tc.learn_constraints(train.X, train.U)
    assert model.batched and len(model) == 3
    assert model.ranks.shape == (3,)
    assert model.ranks.tolist() == [1, 1, 1]
    with pytest.raises(AttributeError):
        _ = model.rank
    Nm = model.projection(test.X)
    assert Nm.shape == (3, 80, 2, 2)
    assert model.null_space_component(test.X).shape == (3, 80, 2)
    assert model.constraint(test.X).shape == (3, 80, 1, 2)
    e = nppe(test.N, Nm, test.pi, test.U)
    assert e.shape == (3,)
    assert float(e.max()) < 1e-6
    for b in range(3):
        mb = model[b]
        assert not mb.batched and mb.rank == int(model.ranks[b])
        assert torch.allclose(mb.projection(test.X[b]), Nm[b], rtol=0, atol=1e-14)
        assert torch.allclose(
            mb.null_space_component(test.X[b]),
            model.null_space_component(test.X)[b],
            rtol=0,
            atol=1e-14,
        )
    assert torch.equal(model[-1].projection(test.X[2]), model[2].projection(test.X[2]))
    with pytest.raises(IndexError):
        model[3]
    # A batched model wants (B, N, P) with the same B.
    with pytest.raises(ValueError, match="X"):
        model.projection(test.X[0])
    with pytest.raises(ValueError):
        model.projection(test.X[:2])
