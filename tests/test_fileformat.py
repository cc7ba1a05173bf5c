"""The model file format (torch_constraints.fileformat): save/load round trips, atomic saves,
and the refusal (ValueError naming the file) of truncated, foreign, malicious, mutated and
corrupted files."""

from __future__ import annotations

import builtins
import math
import os
import pickle
import re
import tempfile
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import FAST, examples, predictions
from hypothesis import Phase, event, example, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import torch_constraints as tc
from torch_constraints.systems import toy

DT = torch.float64


# --------------------------------------------------------------------------- save and load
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


# --------------------------------------------------------------------------- properties: any file
@pytest.fixture(scope="module")
def small_model():
    d = toy.generate("linear", 40, seed=6)[0]
    return d, tc.learn_constraints(d.X, d.U, ns_basis=4, constraint_basis=4, **FAST)


_foreign = st.recursive(
    st.one_of(
        st.none(), st.booleans(), st.integers(-5, 5), st.floats(), st.text(max_size=6),
        hnp.arrays(
            st.sampled_from(["<f8", "<f4", "<i8", "|b1"]), hnp.array_shapes(max_dims=3, max_side=3)
        ).map(torch.from_numpy),
    ),
    lambda c: st.one_of(st.lists(c, max_size=3), st.dictionaries(st.text(max_size=6), c, max_size=3)),
    max_leaves=8,
)  # fmt: skip


@examples("load")
@given(kind=st.sampled_from(["truncated", "bytes", "foreign"]), data=st.data())
def test_load_truncated_random_or_foreign_file_property(small_model, kind, data):
    """A model file cut at any length, random bytes, or a torch file of any other object (here
    nested lists, dicts and tensors without the model header): ``load`` raises ValueError
    naming the file. (Files *with* the header but corrupted contents:
    test_load_mutated_model_file_property and test_load_bit_flips.)"""
    _, model = small_model
    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / "m.pt"
        if kind == "truncated":
            model.save(p)
            raw = p.read_bytes()
            p.write_bytes(raw[: data.draw(st.integers(0, len(raw) - 1), label="length")])
        elif kind == "bytes":
            p.write_bytes(data.draw(st.binary(max_size=300), label="content"))
        else:
            torch.save(data.draw(_foreign, label="object"), p)
        event(kind)
        with pytest.raises(ValueError) as e:
            tc.load(p)
        assert str(p) in str(e.value)


_STATE_PATHS = [
    ("format",), ("version",), ("config",), ("batched",), ("has_features",), ("ns",),
    ("ns", "centres"), ("ns", "width"), ("ns", "weight"), ("ns", "scale"), ("cm",),
    ("cm", "centres"), ("cm", "width"), ("cm", "weights"), ("cm", "active"), ("cm", "row_dim"),
    ("eq10",), ("ns_cost",),
]  # fmt: skip

_replacements = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-3, 5),
    st.floats(allow_nan=True),
    st.text(max_size=8),
    st.lists(st.integers(0, 3), max_size=3),
    st.dictionaries(st.sampled_from(["a", "centres"]), st.integers(0, 2), max_size=2),
    hnp.arrays(
        st.sampled_from(["<f8", "<f4", "<i8", "|b1"]), hnp.array_shapes(min_dims=0, max_dims=4, max_side=5)
    ).map(torch.from_numpy),
)


@settings(examples("mutate"), phases=[Phase.explicit, Phase.generate])
@given(where=st.sampled_from(_STATE_PATHS), value=_replacements, delete=st.booleans())
@example(where=("batched",), value=True, delete=False)  # found by the long profile
def test_load_mutated_model_file_property(small_model, where, value, delete):
    """A model file (right header) with one field changed or deleted: ``load`` should raise
    ValueError naming the file, or give a model whose predictions work (right shapes, finite).
    A flipped ``batched`` flag gives another valid model, a batch of one, which takes
    ``(1, N, P)`` states (files written by ``save`` carry the checksum: refused on load)."""
    d, model = small_model
    state = model.state()
    node = state
    for k in where[:-1]:
        node = node[k]
    if delete:
        del node[where[-1]]
    else:
        node[where[-1]] = value
    from torch_constraints.fileformat import _digest

    state["sha256"] = _digest(state)  # a valid checksum: exercise the checks behind it
    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / "m.pt"
        torch.save(state, p)
        try:
            loaded = tc.load(p)
        except ValueError as e:
            assert str(p) in str(e), str(e)
            return
        X = d.X[None] if loaded.batched else d.X
        P = loaded.projection(X)
        assert P.shape == (*X.shape[:-1], 2, 2) and bool(torch.isfinite(P).all())
        if loaded.null_space_model is not None:
            assert bool(torch.isfinite(loaded.null_space_component(X)).all())


# --------------------------------------------------------------------------- versions, objects, bit flips
@pytest.mark.parametrize("version", [None, 0, "1", 1.0 + 1e-9, -1, 10**6])
def test_load_wrong_or_missing_format_version(tmp_path, small_model, version):
    """A file with another, a missing or a non-integer format version is refused, the message
    naming the version and the file (test_load_foreign_torch_files covers version + 1)."""
    _, model = small_model
    state = model.state()
    if version is None:
        del state["version"]
    else:
        state["version"] = version
    p = tmp_path / "m.pt"
    torch.save(state, p)
    with pytest.raises(ValueError, match="version") as e:
        tc.load(p)
    assert str(p) in str(e.value)


def test_saved_file_carries_format_version(tmp_path, small_model):
    _, model = small_model
    p = tmp_path / "m.pt"
    model.save(p)
    raw = torch.load(p, weights_only=True)
    assert (
        raw["format"] == "torch_constraints.LearnedConstraints" and raw["version"] == tc.FORMAT_VERSION == 2
    )


def test_load_refuses_disallowed_objects(tmp_path, small_model):
    """Objects that weights_only unpickling does not allow (here a datetime and a numpy array)
    inside an otherwise valid model file: refused, nothing constructed."""
    import datetime

    _, model = small_model
    for bad in (datetime.datetime(2020, 1, 1), np.zeros(3)):
        state = model.state()
        state["eq10"] = bad
        p = tmp_path / "m.pt"
        torch.save(state, p)
        with pytest.raises(ValueError, match=re.escape(str(p))):
            tc.load(p)


def test_load_bit_flips(tmp_path, small_model):
    d, model = small_model
    p = tmp_path / "m.pt"
    model.save(p)
    raw = p.read_bytes()
    ref = model.projection(d.X)
    rng = np.random.default_rng(1)
    bad = []
    for _ in range(200):
        b = bytearray(raw)
        at = int(rng.integers(len(b)))
        b[at] ^= 1 << int(rng.integers(8))
        q = tmp_path / "f.pt"
        q.write_bytes(bytes(b))
        try:
            same = torch.equal(tc.load(q).projection(d.X), ref)
        except ValueError as e:
            same = str(q) in str(e)  # refused, naming the file: fine
        if not same:
            bad.append(at)
    assert not bad, (
        f"{len(bad)} flips (at bytes {bad[:8]}...) loaded a different model or gave an unclear error"
    )


def test_digest_of_odd_strides():
    """A size-1 dimension may carry any stride (a bit flip in a file's stride field did):
    the file digest hashes the values, as of a standard-layout copy, instead of failing."""
    from torch_constraints.fileformat import _digest

    odd = torch.as_strided(torch.arange(40, dtype=torch.float64), (1,), (33,))
    assert _digest({"w": odd}) == _digest({"w": torch.tensor([0.0], dtype=torch.float64)})
    assert _digest({"w": odd}) != _digest({"w": torch.tensor([1.0], dtype=torch.float64)})


def test_load_inconsistent_shapes(tmp_path, small_model):
    d, model = small_model
    state = model.state()
    state["ns"]["weight"] = torch.zeros(1, 7, 2, dtype=torch.float64)  # 4 RBFs in the basis
    p = tmp_path / "m.pt"
    torch.save(state, p)
    try:
        m = tc.load(p)
    except ValueError:
        return
    m.null_space_component(d.X)


def _signed(state: dict) -> dict:
    from torch_constraints.fileformat import _digest

    state.pop("sha256", None)
    state["sha256"] = _digest(state)
    return state


@pytest.mark.parametrize(
    "change, fragment",
    [
        (lambda s: s.update(config=s["config"].replace('"state_dim": 2', '"state_dim": 5')), "state_dim=5"),
        (
            lambda s: s.update(config=s["config"].replace('"action_dim": 2', '"action_dim": 7')),
            "action_dim=7",
        ),
        (lambda s: s.update(eq10=torch.zeros(1, 9, dtype=DT)), "eq10 must have shape"),
        (lambda s: s.update(eq10=torch.zeros(3, dtype=DT)), "eq10 must have shape"),
        (lambda s: s["cm"].update(width=-s["cm"]["width"]), "constraint width must be positive"),
        (lambda s: s["ns"].update(width=s["ns"]["width"] * math.inf), "u_ns width must be positive"),
        (lambda s: s["cm"].update(state_scale=torch.zeros_like(s["cm"]["state_scale"])), "state scale"),
        (lambda s: s.update(ns_cost=torch.zeros(2, dtype=DT)), "ns_cost must have shape"),
    ],
)
def test_load_checks_the_configuration_against_the_tensors(tmp_path, small_model, change, fragment):
    """A checksummed file whose configuration, eq. (10) curve or widths do not fit its tensors
    (a lying P/Q, a wrong-length eq10, a negative width) is refused on load."""
    _, model = small_model
    state = model.state()
    change(state)
    p = tmp_path / "m.pt"
    torch.save(_signed(state), p)
    with pytest.raises(ValueError, match=re.escape(fragment)):
        tc.load(p)


def test_load_names_folders_and_pipes(tmp_path, small_model):
    _, model = small_model
    with pytest.raises(ValueError, match="is a folder, not a model file"):
        tc.load(tmp_path)
    (tmp_path / "ens").mkdir()
    (tmp_path / "ens" / "ensemble.json").write_text("{}")
    with pytest.raises(ValueError, match="use load_ensemble"):
        tc.load(tmp_path / "ens")
    fifo = tmp_path / "pipe.pt"
    os.mkfifo(fifo)
    with pytest.raises(ValueError, match="not a regular file"):
        tc.load(fifo)  # refused before opening it (opening a FIFO would block)


class _Foreign:
    """A class torch's safe loader does not allow."""


def test_load_never_advises_unsafe_loading(tmp_path):
    p = tmp_path / "foreign.pt"
    torch.save({"format": "x", "obj": _Foreign()}, p)
    with pytest.raises(ValueError) as e:
        tc.load(p)
    assert "weights_only" not in str(e.value) and "refused" in str(e.value)
    p.write_bytes(b"garbage bytes")
    with pytest.raises(ValueError) as e:
        tc.load(p)
    assert "weights_only" not in str(e.value)


@pytest.mark.parametrize("umask, mode", [(0o027, 0o640), (0o022, 0o644), (0o077, 0o600)])
def test_saved_files_honour_the_umask(tmp_path, small_model, umask, mode):
    _, model = small_model
    old = os.umask(umask)
    try:
        model.save(tmp_path / "a.pt")
    finally:
        os.umask(old)
    assert (tmp_path / "a.pt").stat().st_mode & 0o777 == mode


def test_save_removes_temporary_files_of_killed_writers(tmp_path, small_model):
    """Leftover temporary files of writers that no longer run are removed by the next save; a
    live writer's (this process's, another file's) are kept."""
    import subprocess

    from torch_constraints._files import _host

    _, model = small_model
    dead = subprocess.Popen(["true"])
    dead.wait()
    stale = tmp_path / f".m.pt.{_host()}-{dead.pid}.abc123.tmp"
    live = tmp_path / f".m.pt.{_host()}-{os.getppid()}.def456.tmp"
    other = tmp_path / f".n.pt.{_host()}-{dead.pid}.abc123.tmp"
    for f in (stale, live, other):
        f.write_bytes(b"partial")
    model.save(tmp_path / "m.pt")
    assert not stale.exists() and live.exists() and other.exists()


def test_save_errors_name_the_target_not_a_temporary_file(tmp_path, small_model):
    _, model = small_model
    with pytest.raises(OSError) as e:
        model.save(tmp_path / "missing" / "m.pt")
    assert "m.pt" in str(e.value) and ".tmp" not in str(e.value)


def test_killed_saves_leave_the_old_or_the_new_file(tmp_path, small_model, linear_toy_model):
    """Fault injection: a process saving two models in turn over one file is killed at random
    moments; the file always loads as exactly one of them."""
    from helpers import kill_during

    from torch_constraints.fileformat import load_checked

    _, a = small_model
    b = linear_toy_model
    p = tmp_path / "m.pt"
    digests = {a.save(p), b.save(p)}

    def loop():
        while True:
            a.save(p)
            b.save(p)

    def check():
        assert load_checked(p)[1] in digests

    kill_during(loop, check)
