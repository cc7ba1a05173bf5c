"""A batch split over threads (torch_constraints.learn.parallel, ``workers=``): the parts give
each problem the model of one batched solve, errors reach the caller, the logs are joined."""

import pytest
import torch

import torch_constraints as tc
from torch_constraints import trainer as trainer_module
from torch_constraints.learn import parallel
from torch_constraints.systems import toy
from torch_constraints.systems.planar_arm import PlanarArm


def _same_fit(a, b, X):
    """Two fits give the same model and training record, to the bit."""
    assert torch.equal(a.ranks, b.ranks)
    for f in ("projection", "constraint"):
        assert torch.equal(getattr(a, f)(X), getattr(b, f)(X)), f
    ia, ib = a.train_info, b.train_info
    for k in ("eq10", "ns_cost", "row_kind", "choice", "row_ridge"):
        assert torch.equal(getattr(ia, k).nan_to_num(7.0), getattr(ib, k).nan_to_num(7.0)), k


@pytest.mark.parametrize(
    "options",
    [
        {"row_ridge": "auto", "method": "paper"},  # both row ridges grown, per-problem row models
        {"ns_basis": "auto", "objective": "eq10"},  # one basis size for the whole batch
        {"features": "phi"},  # Alg. 1 on the arm
        {"null_space_component": "true"},  # step 1 skipped
    ],
    ids=["ridge-auto", "ns-auto", "alg1", "given-u_ns"],
)
def test_batch_split_over_threads_equals_one_batched_solve(options):
    """``workers``: parts of a batch in threads give each problem the model of one batched
    solve, to the bit (every solve here is in one chunk of points; mutation-checked: a part
    that took another problem's data or seed fails it), and torch's thread count is restored."""
    if "features" in options or "null_space_component" in options:
        arm = PlanarArm()
        ds = [arm.generate("xz", n_traj=5, n_steps=16, seed=s) for s in range(4)]
        X, U = torch.stack([d.X for d in ds]), torch.stack([d.U for d in ds])
        kw = {"centres": "kmeans", "ns_basis": 10, "constraint_basis": 6}
        if "features" in options:
            kw["features"] = lambda x: arm.task(x)[1]
        else:
            kw["null_space_component"] = torch.stack([d.u_ns for d in ds])
    else:
        tr = toy.generate("limit_cycle", 60, trials=4, seed=8)
        X, U, kw = tr.X, tr.U, dict(options)
    threads = torch.get_num_threads()
    one = tc.learn_constraints(X, U, workers=1, **kw)
    # parts of two problems (a part of one runs torch's single-matrix kernels: rounding apart)
    split = tc.learn_constraints(X, U, workers=2, **kw)
    assert torch.get_num_threads() == threads
    _same_fit(one, split, X)
    if "null_space_component" not in kw:
        assert torch.equal(one.null_space_component(X), split.null_space_component(X))


def test_batch_split_errors_and_worker_count(monkeypatch):
    tr = toy.generate("linear", 40, trials=4, seed=9)
    with pytest.raises(ValueError, match="workers"):
        tc.learn_constraints(tr.X, tr.U, workers=0)
    with pytest.raises(ValueError, match="workers"):
        tc.learn_constraints(tr.X, tr.U, workers="many")
    n = parallel.SPLIT_MIN_PROBLEMS
    monkeypatch.setattr(torch, "get_num_threads", lambda: 2)
    assert parallel.n_workers("auto", torch.zeros(2 * n, 3, 2)) == 2
    assert parallel.n_workers("auto", torch.zeros(2 * n - 1, 3, 2)) == 1  # small batches: one solve
    monkeypatch.undo()
    assert parallel.n_workers(8, torch.zeros(3, 3, 2)) == 3  # at most B

    # an error in a worker thread reaches the caller, and the thread count is restored
    threads = torch.get_num_threads()
    fit = trainer_module.Trainer._fit

    def fail_on_last(self, stages, X, *a):
        if X.shape[0] == 1:
            raise FloatingPointError("boom")
        return fit(self, stages, X, *a)

    monkeypatch.setattr(trainer_module.Trainer, "_fit", fail_on_last)
    with pytest.raises(FloatingPointError, match="boom"):
        tc.learn_constraints(tr.X[:3], tr.U[:3], workers=3, method="paper")
    assert torch.get_num_threads() == threads


def test_merged_logs_of_batch_parts():
    """The logs of two parts become one log over all problems: entries of a tag joined in
    order, ``nan`` where a part has none or stopped earlier."""
    h = lambda T, B, C, v: torch.full((T, B, C), float(v))  # noqa: E731
    a = [("step1", h(3, 2, 1, 1)), ("rows/r0", h(2, 2, 2, 2)), ("rows/r0", h(1, 2, 1, 3))]
    b = [("step1", h(5, 1, 1, 4)), ("rows/refine", h(2, 1, 1, 5))]
    out = parallel.merge_logs([a, b], [2, 1])
    assert [t for t, _ in out] == ["step1", "rows/r0", "rows/r0", "rows/refine"]
    step1 = out[0][1]
    assert step1.shape == (5, 3, 1)
    assert bool((step1[:3, :2] == 1).all()) and bool(step1[3:, :2].isnan().all())
    assert bool((step1[:, 2] == 4).all())
    r0 = out[1][1]
    assert r0.shape == (2, 3, 2) and bool((r0[:, :2] == 2).all()) and bool(r0[:, 2].isnan().all())
    assert bool((out[2][1][:, :2] == 3).all())
    refine = out[3][1]
    assert bool(refine[:, :2].isnan().all()) and bool((refine[:, 2] == 5).all())


_INTERRUPTED_FIT = r"""
import os, signal, sys, threading, time
import torch
import torch_constraints as tc
from torch_constraints.systems import toy

# Python's own Ctrl-C handler even when started with SIGINT ignored (a background job of a
# non-interactive shell inherits SIG_IGN, and Python then leaves it ignored)
signal.signal(signal.SIGINT, signal.default_int_handler)
torch.set_num_threads(2)
d = toy.generate("sinusoidal", 300, trials=64, seed=0)
threading.Timer(1.5, lambda: os.kill(os.getpid(), signal.SIGINT)).start()
t0 = time.perf_counter()
try:
    tc.learn_constraints(d.X, d.U, workers=2, ns_basis=25, constraint_basis=25)
    print("finished")  # not interrupted: the fit was too short for the test
except KeyboardInterrupt:
    alive = [t.name for t in threading.enumerate() if t is not threading.main_thread()]
    print(f"interrupted after {time.perf_counter() - t0:.1f} s; other threads: {alive}")
"""


def test_ctrl_c_stops_the_worker_threads(tmp_path):
    """SIGINT during a batch split over threads: KeyboardInterrupt reaches the caller once
    every worker has stopped, and the process exits normally (it aborted with ``terminate
    called without an active exception`` while workers ran on)."""
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-c", _INTERRUPTED_FIT], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "interrupted after" in r.stdout and "other threads: []" in r.stdout, r.stdout + r.stderr
    assert "terminate called" not in r.stderr
    seconds = float(r.stdout.split("interrupted after ")[1].split(" s")[0])
    assert seconds < 6  # signalled at 1.5 s: stopped at the next iteration, not at the end of the fit


def test_split_batch_keeps_the_heldout_record():
    """``train_info.heldout`` and ``heldout_share`` of a batch split over threads are those of
    one batched solve (the join dropped them once: ``None`` for split batches)."""
    from torch_constraints.systems import synthetic

    data = [synthetic.curve_normal(300, seed=s) for s in (4, 5)]
    X = torch.stack([d.X for d in data])
    U = torch.stack([d.U for d in data])
    one = tc.learn_constraints(X, U, workers=1)
    two = tc.learn_constraints(X, U, workers=2)
    assert one.train_info.heldout.tolist() == two.train_info.heldout.tolist() == [True, True]
    torch.testing.assert_close(
        two.train_info.heldout_share, one.train_info.heldout_share, rtol=0, atol=1e-9, equal_nan=True
    )
