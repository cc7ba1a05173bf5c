"""The model file format (torch_constraints.fileformat): save/load round trips, atomic saves,
and the refusal (ValueError naming the file) of truncated, foreign, malicious, mutated and
corrupted files."""

import builtins
import os
import pickle

import numpy as np
import pytest
import torch
from helpers import predictions

import torch_constraints as tc
from torch_constraints.systems import toy

DT = torch.float64


# --------------------------------------------------------------------------- files
def test_save_load_round_trip(tmp_path, linear_toy, linear_toy_model):
    _, test = linear_toy
    p = tmp_path / "model.pt"
    linear_toy_model.save(p)
    loaded = tc.load(p)
    assert loaded.rank == linear_toy_model.rank == 1
    assert not loaded.batched
    assert loaded.config == linear_toy_model.config
    assert loaded.dtype == DT
    for a, b in zip(predictions(loaded, test.X), predictions(linear_toy_model, test.X), strict=True):
        assert torch.equal(a, b)
    assert torch.allclose(loaded.eq10, linear_toy_model.eq10, equal_nan=True)
    # Saving again over the same path works (atomic replace) and leaves no temporary files.
    loaded.save(p)
    assert sorted(os.listdir(tmp_path)) == ["model.pt"]
    assert torch.equal(tc.load(str(p)).projection(test.X), linear_toy_model.projection(test.X))


def test_save_load_batched_and_precomputed(tmp_path):
    train = toy.generate("linear", 80, trials=2, seed=5)
    m = tc.learn_constraints(train.X, train.U, null_space_component=train.u_ns)
    p = tmp_path / "batched.pt"
    m.save(p)
    loaded = tc.load(p)
    assert loaded.batched and loaded.ranks.tolist() == m.ranks.tolist() == [1, 1]
    assert torch.equal(loaded.projection(train.X), m.projection(train.X))
    assert torch.equal(loaded[1].projection(train.X[1]), m[1].projection(train.X[1]))
    with pytest.raises(RuntimeError):
        loaded.null_space_component(train.X)


def test_interrupted_save_keeps_earlier_file(tmp_path, linear_toy, linear_toy_model, monkeypatch):
    _, test = linear_toy
    p = tmp_path / "model.pt"
    linear_toy_model.save(p)
    before = p.read_bytes()

    def boom(obj, f, *a, **k):
        f.write(b"partial")
        raise KeyboardInterrupt

    monkeypatch.setattr(torch, "save", boom)
    with pytest.raises(KeyboardInterrupt):
        linear_toy_model.save(p)
    monkeypatch.undo()
    assert p.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ["model.pt"]
    assert torch.equal(tc.load(p).projection(test.X), linear_toy_model.projection(test.X))


def test_load_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError):
        tc.load(tmp_path / "nope.pt")


def test_load_truncated_file(tmp_path, linear_toy_model):
    p = tmp_path / "model.pt"
    linear_toy_model.save(p)
    raw = p.read_bytes()
    for n in (len(raw) // 2, 100, 0):
        q = tmp_path / f"cut{n}.pt"
        q.write_bytes(raw[:n])
        with pytest.raises(ValueError):
            tc.load(q)


def test_load_random_bytes(tmp_path):
    rng = np.random.default_rng(0)
    p = tmp_path / "random.pt"
    p.write_bytes(rng.integers(0, 256, 4096, dtype=np.uint8).tobytes())
    with pytest.raises(ValueError):
        tc.load(p)


def test_load_foreign_torch_files(tmp_path, linear_toy_model):
    p = tmp_path / "foreign.pt"
    torch.save({"a": 1}, p)
    with pytest.raises(ValueError):
        tc.load(p)
    torch.save(torch.zeros(3), p)
    with pytest.raises(ValueError):
        tc.load(p)
    # The right format name but another version.
    state = linear_toy_model.state()
    state["version"] = tc.FORMAT_VERSION + 1
    torch.save(state, p)
    with pytest.raises(ValueError, match="version"):
        tc.load(p)
    # The right header but missing parts.
    state = linear_toy_model.state()
    del state["cm"]
    torch.save(state, p)
    with pytest.raises(ValueError):
        tc.load(p)


_MARKER_ATTR = "_torch_constraints_test_payload_ran"


class _SetFlag:
    """Unpickling this would set a flag on :mod:`builtins`."""

    def __reduce__(self):
        return (exec, (f"import builtins; builtins.{_MARKER_ATTR} = True",))


class _Shell:
    """Unpickling this would run a shell command creating a file."""

    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return (os.system, (f"touch '{self.path}'",))


@pytest.mark.parametrize("writer", ["pickle", "torch.save"])
@pytest.mark.parametrize("wrap", ["bare", "inside_model_state"])
def test_malicious_pickle_is_refused_and_never_runs(tmp_path, linear_toy_model, writer, wrap):
    marker = tmp_path / "payload_ran"
    if hasattr(builtins, _MARKER_ATTR):
        delattr(builtins, _MARKER_ATTR)
    payload = [_SetFlag(), _Shell(marker)]
    if wrap == "bare":
        obj = payload
    else:  # a file that looks like a model, with the payload inside
        obj = linear_toy_model.state()
        obj["cm"] = dict(obj["cm"], centres=payload)
    p = tmp_path / "evil.pt"
    if writer == "pickle":
        with open(p, "wb") as f:
            pickle.dump(obj, f)
    else:
        torch.save(obj, p)
    try:
        with pytest.raises(ValueError):
            tc.load(p)
        assert not hasattr(builtins, _MARKER_ATTR)
        assert not marker.exists()
    finally:
        if hasattr(builtins, _MARKER_ATTR):
            delattr(builtins, _MARKER_ATTR)
