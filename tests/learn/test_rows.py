"""One constraint row (torch_constraints.learn.rows): state-dependent rows of the RBF row model
follow a turning constraint."""

from helpers import SD_SEEDS, assert_projector

import torch_constraints as tc
from torch_constraints.metrics import nppe


def test_state_dependent_constraint_default_options(state_dependent):
    train, test = state_dependent
    model = tc.learn_constraints(train.X, train.U, ns_basis=36)
    assert model.ranks.tolist() == [1] * SD_SEEDS
    e = nppe(test.N, model.projection(test.X), test.pi, test.U)
    assert float(e.median()) <= 1e-4


def test_state_dependent_constraint_without_row_ridge(state_dependent):
    train, test = state_dependent
    model = tc.learn_constraints(train.X, train.U, ns_basis=36, row_ridge=0.0)
    assert model.ranks.tolist() == [1] * SD_SEEDS
    Nm = model.projection(test.X)
    assert_projector(Nm, 1)
    # Measured over 5 x 3 trials: median 1.7e-5, max 1.2e-4 (this batch: max 1.8e-5). The
    # acceptance bar is on the median (1e-4); the max gets a looser 5e-4.
    e = nppe(test.N, Nm, test.pi, test.U)
    assert float(e.median()) <= 1e-4
    assert float(e.max()) <= 5e-4
    # The learnt row follows the true state-dependent direction (up to sign).
    cos = (model.constraint(test.X)[:, :, 0] * test.A[:, :, 0]).sum(-1).abs()
    assert float(cos.min()) > 0.99
