"""The allowed values of the string options (torch_constraints.choices): an unknown value is
refused, naming the option and the value."""

import pytest

import torch_constraints as tc


@pytest.mark.parametrize("kw", ["centres", "objective", "solver", "row_model"])
def test_unknown_keyword_values(xu, kw):
    X, U = xu
    with pytest.raises(ValueError, match=kw) as e:
        tc.learn_constraints(X, U, **{kw: "foo"})
    assert "foo" in str(e.value)
