"""Step 1 (torch_constraints.learn.step1): ``u_ns`` by eq. (6), the model selection of its
basis (``ns_basis="auto"``, ``select_keep``), and problems of one point or one action."""

import warnings

import pytest
import torch
from helpers import ARGUMENTS

import torch_constraints as tc
from torch_constraints.metrics import nppe
from torch_constraints.systems import toy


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


def test_3d_rank2_auto_basis(rank2_data):
    A, (X, U, _, _), (Xt, Ut, pit, Nt) = rank2_data
    # 160 points: "auto" tries the k-means sizes up to N / 4 (10 and 20), keeping this fast.
    model = tc.learn_constraints(X[:160], U[:160], ns_basis="auto", constraint_basis=1)
    assert model.rank == 2
    assert model.config["ns_basis"] in (10, 20)  # the k-means candidates for P = 3, N = 160
    # Measured 4e-9..9e-8 over 5 random A (this one: 6e-9); 1e-6 leaves >= 10x.
    assert float(nppe(Nt, model.projection(Xt), pit, Ut)) < 1e-6


def test_successive_halving_of_step1_candidates():
    """``select_keep``: keeping every candidate is the plain selection (the same model); keeping
    two still recovers a known constant constraint."""
    tr = toy.generate("limit_cycle", 150, trials=4, seed=6)
    te = toy.generate("limit_cycle", 150, trials=4, seed=7, theta=tr.theta)
    plain = tc.learn_constraints(tr.X, tr.U)
    every = tc.learn_constraints(tr.X, tr.U, select_keep=16)  # 4 widths x 4 starts
    assert torch.equal(plain.projection(te.X), every.projection(te.X))
    two = tc.learn_constraints(tr.X, tr.U, select_keep=2)
    assert two.ranks.tolist() == [1] * 4
    assert float(nppe(te.N, two.projection(te.X), te.pi, te.U).max()) < 1e-5
