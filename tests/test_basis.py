"""Tests of the normalised Gaussian RBF features (paper §III-D.1, §IV)."""

import itertools
import math

import pytest
import torch

from torch_constraints import RBFBasis

DT = torch.float64


def _data(B, N, P, seed=0, lo=-1.0, hi=1.0):
    g = torch.Generator().manual_seed(seed)
    return lo + (hi - lo) * torch.rand(B, N, P, generator=g, dtype=DT)


def test_grid_is_4x4_over_bounding_box():
    # A non-square bounding box: x in [-2, 3], y in [0.5, 1.5] (and different per problem).
    g = torch.Generator().manual_seed(1)
    X = torch.rand(2, 200, 2, generator=g, dtype=DT)
    X[0, :, 0] = -2 + 5 * X[0, :, 0]
    X[0, :, 1] = 0.5 + X[0, :, 1]
    basis = RBFBasis.fit(X, 16, centres="grid")
    C = basis.centres
    assert C.shape == (2, 16, 2)
    assert basis.num_basis == 16
    for b in range(2):
        lo, hi = X[b].amin(0), X[b].amax(0)
        axes = [torch.linspace(float(lo[p]), float(hi[p]), 4, dtype=DT) for p in range(2)]
        want = sorted(itertools.product(axes[0].tolist(), axes[1].tolist()))
        got = sorted(map(tuple, C[b].tolist()))
        assert len(got) == 16
        for w, c in zip(want, got, strict=True):
            assert c == pytest.approx(w, abs=1e-12)
        # The grid's corners are the bounding box's corners.
        assert torch.allclose(C[b].amin(0), lo) and torch.allclose(C[b].amax(0), hi)


def test_kmeans_deterministic_and_inside_data():
    X = _data(3, 300, 3, seed=2)
    b1 = RBFBasis.fit(X, 10, centres="kmeans", seed=5)
    b2 = RBFBasis.fit(X, 10, centres="kmeans", seed=5)
    assert b1.centres.shape == (3, 10, 3)
    assert torch.equal(b1.centres, b2.centres)
    assert torch.equal(b1.width, b2.width)
    for b in range(3):
        C = b1.centres[b]
        # Inside the data's bounding box, and distinct (k-means++ seeding, Lloyd means).
        assert bool((C >= X[b].amin(0) - 1e-12).all() and (C <= X[b].amax(0) + 1e-12).all())
        D = torch.cdist(C, C) + torch.eye(10, dtype=DT)
        assert float(D.min()) > 1e-3
        # Lloyd fixed point (or close to it): each centre is near the mean of its cluster.
        lab = torch.cdist(X[b], C).argmin(-1)
        for m in range(10):
            pts = X[b][lab == m]
            assert len(pts) > 0
            assert torch.allclose(pts.mean(0), C[m], atol=0.05)


def test_kmeans_centres_spread_over_clusters():
    # Three well separated blobs, 3 centres: one centre per blob.
    g = torch.Generator().manual_seed(0)
    means = torch.tensor([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [0.0, 10.0, 5.0]], dtype=DT)
    X = (means[:, None, :] + 0.1 * torch.randn(3, 50, 3, generator=g, dtype=DT)).reshape(1, 150, 3)
    C = RBFBasis.fit(X, 3, centres="kmeans", seed=0).centres[0]
    d = torch.cdist(means, C)
    assert float(d.min(1).values.max()) < 0.1
    assert sorted(d.argmin(1).tolist()) == [0, 1, 2]


def test_auto_choice():
    X2 = _data(1, 120, 2, seed=3)
    # P <= 2 and M a perfect square: the grid.
    assert torch.equal(RBFBasis.fit(X2, 16).centres, RBFBasis.fit(X2, 16, centres="grid").centres)
    # P <= 2 but M not a perfect power: k-means.
    auto10 = RBFBasis.fit(X2, 10, seed=4).centres
    assert torch.equal(auto10, RBFBasis.fit(X2, 10, centres="kmeans", seed=4).centres)
    # P = 3: k-means even when M = 27 = 3**3.
    X3 = _data(1, 120, 3, seed=3)
    auto27 = RBFBasis.fit(X3, 27, seed=4).centres
    assert torch.equal(auto27, RBFBasis.fit(X3, 27, centres="kmeans", seed=4).centres)
    assert not torch.allclose(auto27, RBFBasis.fit(X3, 27, centres="grid").centres)


def test_cells_are_the_midpoints_of_equal_cells():
    """``centres="cells"``: k per axis at lo + (i + 1/2) span / k, none on the box's edge; the
    width is the mean distance between these centres."""
    X = _data(2, 200, 2, seed=3)
    basis = RBFBasis.fit(X, 9, centres="cells")
    for b in range(2):
        lo, hi = X[b].amin(0), X[b].amax(0)
        axes = [(lo[p] + (torch.arange(3, dtype=DT) + 0.5) * (hi[p] - lo[p]) / 3).tolist() for p in range(2)]
        want = torch.tensor(sorted(itertools.product(*axes)), dtype=DT)
        got = torch.tensor(sorted(map(tuple, basis.centres[b].tolist())), dtype=DT)
        torch.testing.assert_close(got, want, rtol=0, atol=1e-12)
        C = basis.centres[b]
        D = torch.cdist(C, C)
        torch.testing.assert_close(basis.width[b], D.sum() / (9 * 8), rtol=1e-12, atol=0)
    with pytest.raises(ValueError, match="cells"):
        RBFBasis.fit(X, 8, centres="cells")


@pytest.mark.parametrize("kind,M,P", [("grid", 16, 2), ("cells", 16, 2), ("kmeans", 12, 3), ("grid", 8, 3)])
def test_rows_sum_to_one_and_positive(kind, M, P):
    X = _data(2, 80, P, seed=4)
    basis = RBFBasis.fit(X, M, centres=kind, seed=1)
    Xq = _data(2, 50, P, seed=5, lo=-1.5, hi=1.5)  # includes points outside the data
    beta = basis(Xq)
    assert beta.shape == (2, 50, M)
    assert torch.allclose(beta.sum(-1), torch.ones(2, 50, dtype=DT), atol=1e-12)
    assert bool((beta > 0).all())


def test_forward_matches_normalised_gaussian_formula():
    X = _data(1, 30, 2, seed=6)
    basis = RBFBasis.fit(X, 9, centres="grid")
    C, s = basis.centres[0], float(basis.width[0])
    K = torch.stack(
        [torch.tensor([math.exp(-((x - c) ** 2).sum().item() / (2 * s * s)) for c in C]) for x in X[0]]
    ).to(DT)
    want = K / K.sum(-1, keepdim=True)
    assert torch.allclose(basis(X)[0], want, atol=1e-12)


def test_far_points_do_not_underflow():
    X = _data(1, 30, 2, seed=6)
    basis = RBFBasis.fit(X, 16, centres="grid")
    far = torch.tensor([[[1e3, -1e3], [50.0, 0.0]]], dtype=DT)
    beta = basis(far)
    assert bool(torch.isfinite(beta).all())
    assert torch.allclose(beta.sum(-1), torch.ones(1, 2, dtype=DT))


def test_points_so_far_that_squares_overflow_go_to_the_nearest_centre():
    """Squared distances overflow (1e200): features finite, summing to one, never heavier on a
    farther centre (there the centres are equidistant to float64 precision: uniform); the
    overflow-free path agrees with the plain formula where both work (1e3)."""
    X = _data(1, 30, 2, seed=6)
    basis = RBFBasis.fit(X, 16, centres="grid")
    C = basis.centres[0]
    for far in (torch.tensor([1e200, -3e199], dtype=DT), torch.tensor([-2e190, 7e189], dtype=DT)):
        beta = basis(far[None, None])[0, 0]
        assert bool(torch.isfinite(beta).all()) and float(beta.sum()) == pytest.approx(1.0, abs=1e-12)
        d = (far - C).norm(dim=-1)  # vector_norm scales: no overflow
        order = d.argsort(stable=True)
        assert bool((beta[order][1:] <= beta[order][:-1] * (1 + 1e-12)).all())
    pts = torch.tensor([[1e3, -1e3], [7.0, 2.0]], dtype=DT)
    b = torch.zeros_like(pts[:, 0], dtype=torch.long)
    assert torch.allclose(basis._far(pts, b), basis(pts[None])[0], rtol=0, atol=1e-12)


@pytest.mark.parametrize("scale", [2.0**-600, 2.0**-70, 1e-30, 1e60, 2.0**300])
def test_tiny_and_huge_lengths_measured_in_a_power_of_two_unit(scale):
    """Outside [2^-40, 2^40] the basis works in a power-of-two unit: centres and width scale
    with the data and the features are those of the unscaled data (bitwise for powers of
    two)."""
    X = _data(1, 40, 2, seed=3)
    ref = RBFBasis.fit(X, 9, centres="kmeans")
    basis = RBFBasis.fit(X * scale, 9, centres="kmeans")
    beta, want = basis(X * scale), ref(X)
    if math.log2(scale).is_integer():
        assert torch.equal(beta, want)
        assert torch.equal(basis.width, ref.width * scale)
    else:
        assert torch.allclose(beta, want, rtol=0, atol=1e-9)


def test_buffers_in_state_dict_and_follow_to():
    X = _data(1, 40, 2, seed=7)
    basis = RBFBasis.fit(X, 16)
    sd = basis.state_dict()
    assert set(sd) == {"centres", "width", "scale"}
    assert torch.equal(sd["centres"], basis.centres) and torch.equal(sd["width"], basis.width)
    assert torch.equal(sd["scale"], basis.scale)
    assert list(basis.parameters()) == []  # not trainable parameters
    c64 = basis.centres.clone()
    basis = basis.to(torch.float32)
    assert basis.centres.dtype == torch.float32 and basis.width.dtype == torch.float32
    assert torch.allclose(basis.centres.double(), c64, atol=1e-6)
    beta = basis(X.float())
    assert beta.dtype == torch.float32
    # A fresh module loads the state dict.
    other = RBFBasis(torch.zeros(1, 16, 2, dtype=DT), torch.zeros(1, dtype=DT))
    other.load_state_dict(sd)
    assert torch.equal(other.centres, sd["centres"])


def test_single_basis_function_is_constant_one():
    X = _data(2, 25, 3, seed=8)
    basis = RBFBasis.fit(X, 1)
    assert basis.num_basis == 1
    Xq = _data(2, 7, 3, seed=9, lo=-10, hi=10)
    assert torch.equal(basis(Xq), torch.ones(2, 7, 1, dtype=DT))


@pytest.mark.parametrize("M,P", [(10, 2), (15, 2), (9, 3), (17, 1)])
def test_grid_needs_perfect_power(M, P):
    X = _data(1, 40, P, seed=10)
    if P == 1:
        # Every M is a perfect first power: P = 1 never raises.
        assert RBFBasis.fit(X, M, centres="grid").centres.shape == (1, M, 1)
        return
    with pytest.raises(ValueError, match="grid"):
        RBFBasis.fit(X, M, centres="grid")


def test_unknown_centres_raises():
    with pytest.raises(ValueError, match="centres"):
        RBFBasis.fit(_data(1, 20, 2), 4, centres="foo")


def test_width_is_mean_distance_between_distinct_centres():
    # Data on the unit square: a 2x2 grid puts the centres on its corners. Distances between
    # distinct centres: 4 sides of length 1 and 2 diagonals of length sqrt(2), i.e. a mean of
    # (4 + 2 sqrt 2) / 6 over the 6 unordered (equivalently the 12 ordered) pairs.
    X = torch.tensor([[[0.0, 0.0], [1.0, 1.0], [0.3, 0.7], [1.0, 0.0], [0.2, 0.1]]], dtype=DT)
    basis = RBFBasis.fit(X, 4, centres="grid")
    want = (4 + 2 * math.sqrt(2)) / 6
    assert float(basis.width[0]) == pytest.approx(want, rel=1e-12)
    # width_scale multiplies it.
    assert float(RBFBasis.fit(X, 4, centres="grid", width_scale=0.5).width[0]) == pytest.approx(
        want / 2, rel=1e-12
    )
    # A 1-D example with three grid centres 0, 1, 2: distances 1, 1, 2 -> mean 4/3.
    X1 = torch.tensor([[[0.0], [2.0], [0.5]]], dtype=DT)
    b1 = RBFBasis.fit(X1, 3, centres="grid")
    assert b1.centres[0, :, 0].tolist() == pytest.approx([0.0, 1.0, 2.0])
    assert float(b1.width[0]) == pytest.approx(4 / 3, rel=1e-12)


def test_width_per_problem_matches_kmeans_centres():
    X = _data(2, 60, 3, seed=11)
    basis = RBFBasis.fit(X, 5, centres="kmeans", seed=0)
    for b in range(2):
        C = basis.centres[b]
        d = [float((C[i] - C[j]).norm()) for i in range(5) for j in range(5) if i != j]
        assert float(basis.width[b]) == pytest.approx(sum(d) / len(d), rel=1e-12)
