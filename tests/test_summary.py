"""The model in words (torch_constraints.summary, ``LearnedConstraints.summary``)."""

from __future__ import annotations

import re

import pytest
import torch

import torch_constraints as tc


def test_summary_of_the_linear_toy(toy_linear, tmp_path):
    """Rank, options, eq. (10) per point (the number evaluate() reports at the chosen rank),
    what training chose, and the learnt row at a state (the true row up to sign)."""
    train, _, model = toy_linear
    text = model.summary(train.X[0])
    assert text.startswith("LearnedConstraints: rank 1 (Algorithm 2), P=2 state and Q=2 action columns")
    assert "method=joint" in text and "training chose: method joint" in text
    curve = dict(kv.split(": ") for kv in text.split("mean ||u||^2): ")[1].splitlines()[0].split("  "))
    e = float(tc.evaluate(model, train.X, train.U)["eq10"])
    assert float(curve["1"]) == pytest.approx(e, rel=1e-3, abs=1e-20)
    row = [float(v) for v in re.search(r"A = \[([^\]]*)\]", text).group(1).split(", ")]
    A = train.A[0] if train.A.ndim == 3 else train.A
    true = A / A.norm()
    assert abs(abs(torch.tensor(row, dtype=torch.float64) @ true.reshape(-1))) == pytest.approx(1, abs=1e-3)
    model.save(tmp_path / "m.pt")
    assert "train_info is not saved" in tc.load(tmp_path / "m.pt").summary()


def test_summary_of_a_batch_asks_for_one_problem():
    from torch_constraints.systems import toy

    d = toy.generate("linear", 60, trials=2, seed=0)
    m = tc.learn_constraints(d.X, d.U, ns_basis=9, constraint_basis=4)
    with pytest.raises(ValueError, match=r"model\[b\]\.summary"):
        m.summary()
    assert "rank 1" in m[1].summary()
