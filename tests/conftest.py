"""Fixtures shared by the test modules (plain helpers: helpers.py).

The data and model fixtures are session-scoped: each is built once per run, and no test
changes what they return."""

import pytest
import torch

import torch_constraints as tc
from torch_constraints.systems import toy


@pytest.fixture(autouse=True, scope="session")
def _one_thread():
    # The solvers run many small ops; with 2 intra-op threads on a busy 2-core machine they
    # were measured to slow down 10-20x at random (thread contention). One thread is steady.
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="session")
def xu():
    """``(X, U)`` of 40 points of the linear toy (for argument checks)."""
    d = toy.generate("linear", 40, seed=6)[0]
    return d.X, d.U


@pytest.fixture(scope="session")
def linear_toy():
    """``(train, test)``: 100 training and 60 test points of one linear toy constraint."""
    train = toy.generate("linear", 100, seed=3)[0]
    test = toy.generate("linear", 60, seed=4, theta=train.theta)[0]
    return train, test


@pytest.fixture(scope="session")
def linear_toy_model(linear_toy):
    """The default model of ``linear_toy``'s training points (rank 1)."""
    train, _ = linear_toy
    return tc.learn_constraints(train.X, train.U)
