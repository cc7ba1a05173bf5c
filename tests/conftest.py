"""Fixtures shared by the test modules (plain helpers: helpers.py).

The data and model fixtures are session-scoped: each is built once per run, and no test
changes what they return."""

import pytest
import torch
from helpers import const_3d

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


@pytest.fixture(scope="session")
def toy_linear():
    """``(train, test, model)``: 150 training and test points of one linear toy constraint and
    the default model of the training points (rank 1)."""
    train = toy.generate("linear", 150, seed=1)[0]
    test = toy.generate("linear", 150, seed=11, theta=train.theta)[0]
    model = tc.learn_constraints(train.X, train.U)
    return train, test, model


@pytest.fixture(scope="session")
def rank2_data():
    """``(A, train, test)``: a constant rank-2 constraint ``A (2, 3)`` and 300 training and test
    points of :func:`helpers.const_3d` each."""
    A = torch.linalg.qr(torch.randn(3, 2, generator=torch.Generator().manual_seed(3), dtype=torch.float64))[
        0
    ].T
    return A, const_3d(300, 1, A), const_3d(300, 2, A)


@pytest.fixture(scope="session")
def limit_cycle_data():
    """``(train, test)``: 150 training and test points of one limit-cycle toy constraint."""
    train = toy.generate("limit_cycle", 150, seed=0)[0]
    test = toy.generate("limit_cycle", 150, seed=1, theta=train.theta)[0]
    return train, test
