"""Step 1 (torch_constraints.learn.step1): ``u_ns`` by eq. (6), the model selection of its
basis (``ns_basis="auto"``, ``select_keep``), and problems of one point or one action."""

import warnings

import pytest
import torch
from helpers import ARGUMENTS

import torch_constraints as tc


def test_ns_basis_1_single_action():
    g = torch.Generator().manual_seed(0)
    X = torch.rand(20, 2, generator=g, dtype=torch.float64)
    U = 1 + 0.1 * torch.rand(20, 1, generator=g, dtype=torch.float64)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        m = tc.learn_constraints(X, U, ns_basis=1, constraint_basis=1)
    assert bool(torch.isfinite(m.null_space_component(X)).all())


@pytest.mark.parametrize("q, dtype", [(2, torch.float64), (3, torch.float64), (2, torch.float32)])
def test_single_point_step1(q, dtype):
    X = torch.tensor([[0.3]], dtype=torch.float64)
    U = torch.randn(1, q, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    try:
        m = tc.learn_constraints(X, U, ns_basis=1, constraint_basis=1, dtype=dtype)
    except (TypeError, ValueError) as e:  # refusing one point by name would be right too
        assert ARGUMENTS.search(str(e))
        return
    assert bool(torch.isfinite(m.null_space_component(X)).all())
    assert bool(torch.isfinite(m.projection(X)).all())
