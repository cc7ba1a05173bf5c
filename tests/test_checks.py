"""The input checks of the public API (torch_constraints.checks), through
:func:`torch_constraints.learn_constraints`: types, finite values, magnitudes, basis sizes."""

import numpy as np
import pytest
import torch

import torch_constraints as tc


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
