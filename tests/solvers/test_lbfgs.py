"""The L-BFGS solver (torch_constraints.solvers.lbfgs) in learning runs: Alg. 2 on the toy
system, and float32 (its best finite iterate is returned); what every solver must do:
test_contract.py."""

import numpy as np
import pytest
import torch

import torch_constraints as tc
from torch_constraints.metrics import nppe
from torch_constraints.systems import toy


def test_solver_lbfgs(toy_linear):
    train, test, _ = toy_linear
    # A fixed u_ns width and constant rows: LBFGS runs problem by problem, and the width search
    # (5 candidates) and the row-model choice would make this test slow (~15 s).
    model = tc.learn_constraints(train.X, train.U, solver="lbfgs", ns_width=1.0, constraint_basis=1)
    assert model.rank == 1
    # Measured 3e-10..4.6e-6 over 5 toy seeds (this one: 4e-9): LBFGS stops less tightly than LM.
    assert float(nppe(test.N, model.projection(test.X), test.pi, test.U)) < 1e-5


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
