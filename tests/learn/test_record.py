"""What a fit reports (torch_constraints.learn.record): the progress bars of its stages and
solves are shown on request and all closed."""

import sys

from tqdm import tqdm

import torch_constraints as tc


def test_progress_bars_close(limit_cycle_data, capsys, monkeypatch):
    train, _ = limit_cycle_data
    tc.learn_constraints(train.X, train.U, progress=True)
    assert capsys.readouterr().err == ""  # not a terminal: no bars (logs stay clean)
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True, raising=False)  # a terminal
    before = len(tqdm._instances)
    tc.learn_constraints(train.X, train.U, progress=True, method="paper")
    err = capsys.readouterr().err
    assert "step 1 (eq. 6)" in err and "rank" in err
    assert len(tqdm._instances) == before  # every bar was closed
    # the default: the closed form is exact on these data, and its bar is the one shown
    tc.learn_constraints(train.X, train.U, progress=True)
    err = capsys.readouterr().err
    assert "closed form" in err and "step 1 (eq. 6)" not in err
    assert len(tqdm._instances) == before
    tc.learn_constraints(train.X, train.U)
    assert capsys.readouterr().err == ""  # quiet by default
