"""Fixtures of the tests of the learning stages (torch_constraints.learn)."""

import pytest
from helpers import SD_SEEDS

from torch_constraints.systems import toy


@pytest.fixture(scope="session")
def state_dependent():
    """``(train, test)``: :data:`helpers.SD_SEEDS` trials of 500 points of the state-dependent toy
    constraint each."""
    train = toy.generate("linear", 500, trials=SD_SEEDS, seed=21, constraint="state_dependent")
    test = toy.generate("linear", 500, trials=SD_SEEDS, seed=22, constraint="state_dependent")
    return train, test
