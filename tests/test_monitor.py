"""Tensorboard monitoring of training runs (torch_constraints.monitor): the logged tags and
values, run folders side by side, batches and solves on some problems."""

from __future__ import annotations

import math
import os

import pytest
from helpers import events

import torch_constraints as tc
from torch_constraints.systems import toy


def test_refit_is_logged(limit_cycle_data, tmp_path):
    train, _ = limit_cycle_data
    model = tc.learn_constraints(
        train.X, train.U, log_dir=tmp_path, run_name="refit", refine="eq10", method="paper"
    )
    ea = events(model.run_dir)
    assert ea.Scalars("refine/refitted")[0].value == int(model.train_info.refined[0]) == 1
    plain = tc.learn_constraints(train.X, train.U, log_dir=tmp_path, run_name="plain")
    assert "refine/refitted" not in events(plain.run_dir).Tags()["scalars"]
    two = toy.generate("limit_cycle", 150, trials=2, seed=4)
    models = tc.learn_constraints(
        two.X, two.U, log_dir=tmp_path, run_name="two", refine="eq10", method="paper"
    )
    ea = events(models.run_dir)
    for b in range(2):
        assert ea.Scalars(f"problem{b}/refine/refitted")[0].value == int(models.train_info.refined[b])
    assert ea.Scalars("mean/refine/refitted")[0].value == float(models.train_info.refined.double().mean())


def test_logged_tags_and_eq10_match_the_trainer(limit_cycle_data, tmp_path):
    train, _ = limit_cycle_data
    model = tc.learn_constraints(train.X, train.U, log_dir=tmp_path, run_name="toy", method="paper")
    assert model.run_dir == os.fspath(tmp_path / "toy")
    ea = events(model.run_dir)
    scalars = set(ea.Tags()["scalars"])
    assert {"step1/eq6/restart0", "rank/eq10", "rank/chosen", "rank/eq10_chosen"} <= scalars
    row_tags = [t for t in scalars if t.startswith("rows/") and t.endswith("/restart0")]
    assert any("/row0/" in t for t in row_tags)
    assert any("refine_eq10" in t for t in row_tags)  # the last kept row's eq. (10) refit
    # eq. (10) at every candidate rank equals the Trainer's own per point (stored as float32),
    # the unit evaluate() reports: on the training data the same number for the chosen rank
    logged = {e.step: e.value for e in ea.Scalars("rank/eq10")}
    eq10 = model.eq10 / train.X.shape[0]
    e = float(tc.evaluate(model, train.X, train.U)["eq10"])
    assert e == pytest.approx(float(eq10[model.rank]), rel=1e-9)
    assert sorted(logged) == [s for s in range(len(eq10)) if math.isfinite(float(eq10[s]))]
    for s, v in logged.items():
        assert v == pytest.approx(float(eq10[s]), rel=1e-6)
    assert ea.Scalars("rank/chosen")[0].value == model.rank == 1
    assert ea.Scalars("rank/eq10_chosen")[0].value == pytest.approx(float(eq10[model.rank]), rel=1e-6)
    # step 1: eq. (6) falls (LM accepts only decreasing steps) and ends at the model's cost
    e6 = [e.value for e in ea.Scalars("step1/eq6/restart0")]
    assert all(b <= a * (1 + 1e-6) for a, b in zip(e6, e6[1:], strict=False))
    assert e6[-1] == pytest.approx(float(model.ns_cost), rel=1e-5, abs=1e-12)
    assert {"figures/rank_curve", "figures/field"} <= set(ea.Tags()["images"])
    # hparams sit in the same run folder
    assert "hparam/rank" in scalars and ea.Scalars("hparam/rank")[0].value == 1


def test_runs_side_by_side(limit_cycle_data, tmp_path):
    train, _ = limit_cycle_data
    a = tc.learn_constraints(train.X, train.U, log_dir=tmp_path, run_name="same", max_rank=1)
    b = tc.learn_constraints(train.X, train.U, log_dir=tmp_path, run_name="same", max_rank=1)
    c = tc.learn_constraints(train.X, train.U, log_dir=tmp_path, max_rank=1)
    assert a.run_dir != b.run_dir and b.run_dir.endswith("same-2")
    assert os.path.basename(c.run_dir).endswith("-alg2")
    assert sorted(os.listdir(tmp_path)) == sorted(os.path.basename(m.run_dir) for m in (a, b, c))
    with pytest.raises(ValueError, match="run_name"):
        tc.learn_constraints(train.X, train.U, log_dir=tmp_path, run_name="../escape")


def test_batched_runs_log_each_problem(tmp_path):
    d = toy.generate("linear", 100, trials=2, seed=3)
    models = tc.learn_constraints(d.X, d.U, log_dir=tmp_path, run_name="batch")
    ea = events(models.run_dir)
    for b in range(2):
        assert ea.Scalars(f"problem{b}/rank/chosen")[0].value == int(models.ranks[b])
        logged = [e.value for e in ea.Scalars(f"problem{b}/rank/eq10")]
        finite = [float(v) / d.X.shape[1] for v in models.eq10[b] if math.isfinite(float(v))]
        assert logged == pytest.approx(finite, rel=1e-6)


def test_solves_on_some_problems_are_logged_under_those_problems(tmp_path):
    """A batch of a rank-1 toy problem and a u = pi one (rank 0): the eq. (10) refit of the
    last kept row runs for problem 0 only, the eq. (10) retry of a rejected first row
    (Trainer._retry_first_row) for problem 1 only; each is logged under its own problem."""
    d = toy.generate("linear", 100, trials=2, seed=3)
    U = d.U.clone()
    U[1] = d.pi[1]  # no task part
    models = tc.learn_constraints(
        d.X, U, log_dir=tmp_path, run_name="mixed_ranks", row_model="constant", method="paper"
    )
    assert models.ranks.tolist() == [1, 0]
    scalars = set(events(models.run_dir).Tags()["scalars"])
    refine = {t.split("/")[0] for t in scalars if "/refine_eq10/" in t}
    retry = {t.split("/")[0] for t in scalars if "/retry_eq10/" in t}
    assert refine == {"problem0"} and retry == {"problem1"}
    # above select_points the kept rows are polished on all points: problem 0 only
    models = tc.learn_constraints(
        d.X, U, log_dir=tmp_path, run_name="polish", row_model="constant", select_points=60, method="paper"
    )
    assert models.ranks.tolist() == [1, 0]
    scalars = set(events(models.run_dir).Tags()["scalars"])
    assert {t.split("/")[0] for t in scalars if "/polish/" in t} == {"problem0"}


def test_runs_started_at_once_get_their_own_folders(tmp_path):
    """Processes creating the default-named run folder in one log_dir at the same moment: each
    gets its own folder (a check-then-create collided)."""
    import time

    from torch_constraints.monitor import new_run_dir

    pids, start = [], time.time() + 0.3
    for _ in range(6):
        pid = os.fork()
        if pid == 0:
            code = 1
            try:
                while time.time() < start:
                    pass
                new_run_dir(tmp_path / "logs", "same-second", 2, 1)
                code = 0
            finally:
                os._exit(code)
        pids.append(pid)
    assert [os.waitstatus_to_exitcode(os.waitpid(p, 0)[1]) for p in pids] == [0] * 6
    assert len(list((tmp_path / "logs").iterdir())) == 6


def _interrupt_at_rows(monkeypatch, seen: list):
    """The first final row solve reads the run folder's events (what tensorboard would show
    then) into ``seen`` and raises ``KeyboardInterrupt`` (a Ctrl-C during step 2)."""
    from torch_constraints.learn.rank import RankGrowth

    def grow(self, data, S_max, model, recorder, *args, **kw):
        if recorder.final:
            run = next(p for p in seen[0].iterdir() if p.is_dir())
            seen.append((data.B, set(events(str(run)).Tags()["scalars"])))
            raise KeyboardInterrupt
        return grow.orig(self, data, S_max, model, recorder, *args, **kw)

    grow.orig = RankGrowth.grow
    monkeypatch.setattr(RankGrowth, "grow", grow)


@pytest.mark.parametrize("B, workers", [(1, 1), (5, 2)])
def test_curves_appear_while_the_fit_runs_and_survive_an_interrupt(tmp_path, monkeypatch, B, workers):
    """Step 1's eq. (6) curve is in the run folder, flushed, before step 2 starts (also from the
    worker threads of a split batch, under each problem's own prefix), and still there after
    a Ctrl-C ends the fit."""
    d = toy.generate("limit_cycle", 120, trials=B, seed=2)
    X, U = (d.X[0], d.U[0]) if B == 1 else (d.X, d.U)
    seen: list = [tmp_path]
    _interrupt_at_rows(monkeypatch, seen)
    with pytest.raises(KeyboardInterrupt):
        tc.learn_constraints(X, U, log_dir=tmp_path, method="paper", ns_basis=9, workers=workers)
    want = {"step1/eq6/restart0"} if B == 1 else {f"problem{b}/step1/eq6/restart0" for b in range(4)}
    # during the fit: the problems of the part that reached step 2 first (parts 0-2 and 3-4;
    # the other part may be writing at that moment)
    part_size, during = seen[1]
    mine = (
        {"step1/eq6/restart0"}
        if B == 1
        else {t for t in want if int(t[7]) < 3}
        if part_size == 3
        else {"problem3/step1/eq6/restart0"}
    )
    assert mine <= during, during
    run = next(p for p in tmp_path.iterdir() if p.is_dir())
    ea = events(str(run))
    assert want <= set(ea.Tags()["scalars"])  # after the interrupt
    assert "problem4/step1/eq6/restart0" not in ea.Tags()["scalars"]  # LOG_PROBLEMS = 4
    tag = sorted(want)[0]
    assert len(ea.Scalars(tag)) >= 2 and all(math.isfinite(e.value) for e in ea.Scalars(tag))


def test_live_curves_are_the_finished_fits(limit_cycle_data, tmp_path):
    """Written live or at the end, a finished fit's solver curves are its ``train_info.log``:
    each tag once per solve, the values of the history."""
    train, _ = limit_cycle_data
    model = tc.learn_constraints(train.X, train.U, log_dir=tmp_path, run_name="live", method="paper")
    ea = events(model.run_dir)
    for tag, hist in model.train_info.log:
        n = sum(1 for t, _ in model.train_info.log if t == tag)
        got = [e.value for e in ea.Scalars(f"{tag}/restart0")]
        finite = [float(v) for v in hist[:, 0, 0] if math.isfinite(float(v))]
        assert len(got) == n * len(finite) if n == 1 else len(got) >= len(finite), tag
        if n == 1:
            assert got == pytest.approx(finite, rel=1e-6), tag  # tensorboard stores float32
