"""Reading recordings (torch_constraints.io): any file gives a checked Recording or a
ValueError naming the file (a property test), and corrupt or out-of-range ``.npz``/``.csv``
files are refused."""

from __future__ import annotations

import io
import math
import os
import re
import struct
import sys
import tempfile
import warnings
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import ARGUMENTS, EXAMPLE_SECONDS, examples, time_limit
from hypothesis import event, given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import torch_constraints as tc
from torch_constraints.systems import toy

# --------------------------------------------------------------------------- properties: any file
CSV_HEADER_TOKENS = ["x0", "x1", "x2", "u0", "u1", "u2", "group", "x3", "u7", " x1 ", "X0", "u", "junk", ""]
CSV_CELLS = [
    "1",
    "-2.5",
    "0",
    "3e2",
    "nan",
    "NaN",
    "inf",
    "-inf",
    "1e400",
    "",
    " 4 ",
    "abc",
    "0x10",
    "1_0",
    "१",
]

float_dtypes = st.sampled_from(
    ["<f8", "<f4", "<f2", ">f8", "<i8", "<i4", "|u1", "|b1", "<c16", "<U3", "<M8[s]"]
)


def _npz_arrays(draw, valid: bool) -> dict:
    """Arrays for an ``.npz``: a consistent recording (``valid``) or any shapes and dtypes."""
    if valid:
        n = draw(st.integers(1, 6))
        p, q = draw(st.integers(1, 3)), draw(st.integers(1, 3))
        el = st.floats(-1e6, 1e6, allow_nan=False)
        out = {
            "X": draw(hnp.arrays("<f8", (n, p), elements=el)),
            "U": draw(hnp.arrays("<f8", (n, q), elements=el)),
        }
        if draw(st.booleans()):
            out["groups"] = draw(hnp.arrays("<i8", (n,), elements=st.integers(-5, 5)))
        for k in draw(st.sets(st.sampled_from(["N", "pi", "u_ns", "u_ts"]))):
            shape = (n, q, q) if k == "N" else (n, q)
            out[k] = draw(hnp.arrays("<f8", shape, elements=el))
        # occasionally spoil one array: a special value or another shape / dtype
        if draw(st.integers(0, 2)) == 0:
            k = draw(st.sampled_from(sorted(out)))
            spoil = draw(st.sampled_from(["nan", "inf", "shape", "dtype", "empty", "drop"]))
            A = out[k]
            if spoil in ("nan", "inf") and A.size:
                A = A.astype(np.float64)
                A.reshape(-1)[draw(st.integers(0, A.size - 1))] = math.nan if spoil == "nan" else math.inf
            elif spoil == "shape":
                A = A.reshape(-1)
            elif spoil == "dtype":
                A = A.astype(draw(st.sampled_from(["<c16", "<U8", "<f4", "|b1", "<i2"])))
            elif spoil == "empty":
                A = A[:0]
            elif spoil == "drop":
                del out[k]
                return out
            out[k] = A
        return out
    keys = draw(st.sets(st.sampled_from(["X", "U", "groups", "N", "pi", "u_ns", "u_ts", "junk"]), max_size=5))
    out = {}
    for k in keys:
        dt = draw(float_dtypes)
        shape = draw(hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=4))
        out[k] = draw(hnp.arrays(dt, shape))
    return out


@st.composite
def recording_files(draw) -> tuple[str, bytes]:
    """``(suffix, content)`` of a file for :func:`read_recording`."""
    kind = draw(
        st.sampled_from(
            ["npz", "npz_valid", "npz_valid", "npz_corrupt", "csv", "csv_valid", "csv_valid", "bytes"]
        )
    )
    if kind in ("npz", "npz_valid", "npz_corrupt"):
        arrays = _npz_arrays(draw, valid=kind != "npz")
        buf = io.BytesIO()
        if draw(st.booleans()):
            np.savez_compressed(buf, **arrays)
        else:
            np.savez(buf, **arrays)
        raw = bytearray(buf.getvalue())
        if kind == "npz_corrupt":
            for op in draw(
                st.lists(st.sampled_from(["flip", "truncate", "overwrite", "append"]), min_size=1, max_size=3)
            ):
                if not raw:
                    break
                if op == "flip":
                    raw[draw(st.integers(0, len(raw) - 1))] ^= 1 << draw(st.integers(0, 7))
                elif op == "truncate":
                    raw = raw[: draw(st.integers(0, len(raw) - 1))]
                elif op == "overwrite":
                    at = draw(st.integers(0, len(raw) - 1))
                    junk = draw(st.binary(min_size=1, max_size=16))
                    raw[at : at + len(junk)] = junk
                else:
                    raw += draw(st.binary(min_size=1, max_size=32))
        return ".npz", bytes(raw)
    if kind == "csv_valid":
        p, q = draw(st.integers(1, 3)), draw(st.integers(1, 3))
        header = [f"x{i}" for i in range(p)] + [f"u{i}" for i in range(q)]
        grouped = draw(st.booleans())
        if grouped:
            header.append("group")
        header = draw(st.permutations(header))
        n = draw(st.integers(0, 6))
        num = st.one_of(st.floats(-1e6, 1e6, allow_nan=False).map(repr), st.integers(-99, 99).map(str))
        rows = [[draw(num) for _ in header] for _ in range(n)]
        if grouped:
            g = header.index("group")
            for r in rows:
                r[g] = str(draw(st.integers(-3, 3)))
        if rows and draw(st.integers(0, 2)) == 0:  # spoil a cell or a row length
            r = draw(st.integers(0, n - 1))
            if draw(st.booleans()):
                rows[r][draw(st.integers(0, len(header) - 1))] = draw(st.sampled_from(CSV_CELLS))
            else:
                rows[r] = rows[r][:-1] if draw(st.booleans()) else rows[r] + ["1"]
        eol = draw(st.sampled_from(["\n", "\r\n"]))
        text = eol.join(",".join(r) for r in [header, *rows]) + draw(st.sampled_from(["", eol, eol * 3]))
        return ".csv", text.encode()
    if kind == "csv":
        header = draw(st.lists(st.sampled_from(CSV_HEADER_TOKENS), max_size=6))
        cell = st.one_of(st.sampled_from(CSV_CELLS), st.floats().map(repr), st.text(max_size=4))
        rows = draw(st.lists(st.lists(cell, max_size=7), max_size=5))
        text = "\n".join(",".join(r) for r in [header, *rows])
        raw = text.encode("utf-8", "surrogatepass")
        if draw(st.integers(0, 4)) == 0:
            raw = draw(st.sampled_from([b"\xef\xbb\xbf", b"\xff\xfe", b"\x00"])) + raw
        return ".csv", raw
    return draw(st.sampled_from([".npz", ".csv", ".txt", ".NPZ", ""])), draw(st.binary(max_size=200))


def _check_recording(rec, path: Path, content: bytes, suffix: str) -> None:
    assert isinstance(rec, tc.io.Recording)
    X, U = rec.X, rec.U
    assert X.dtype == np.float64 and U.dtype == np.float64
    assert X.ndim == 2 and U.ndim == 2 and X.shape[0] == U.shape[0] >= 1
    assert X.shape[1] >= 1 and U.shape[1] >= 1
    assert np.isfinite(X).all() and np.isfinite(U).all()
    N, Q = U.shape
    if rec.groups is not None:
        assert rec.groups.shape == (N,) and rec.groups.dtype == np.int64
    for k, A in rec.truth.items():
        assert A.shape == ((N, Q, Q) if k == "N" else (N, Q)) and np.isfinite(A).all(), k
    if suffix.lower() == ".npz":
        with np.load(io.BytesIO(content), allow_pickle=False) as f:
            assert np.array_equal(X, np.asarray(f["X"]).astype(np.float64))
            if rec.groups is not None:
                assert np.array_equal(
                    rec.groups.astype(np.float64), np.asarray(f["groups"]).astype(np.float64)
                )
    # A recording that reads is one that learn_constraints accepts (or rejects by name).
    try:
        with time_limit(EXAMPLE_SECONDS, "learn_constraints"):
            if X.shape[0] >= 2 and np.abs(U).sum() > 0:
                tc.learn_constraints(X, U, ns_basis=2, constraint_basis=1, max_iter=3, select_iter=2)
    except (TypeError, ValueError) as e:
        assert ARGUMENTS.search(str(e)), str(e)


@examples("read")
@given(file=recording_files())
def test_read_recording_property(file):
    """Any file gives a checked Recording or a ValueError naming the file; nothing else."""
    suffix, content = file
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / f"rec{suffix}"
        path.write_bytes(content)
        with warnings.catch_warnings():
            warnings.simplefilter("error", RuntimeWarning)  # e.g. casts that lose labels
            with time_limit(EXAMPLE_SECONDS, "read_recording"):
                try:
                    rec = tc.read_recording(path)
                except ValueError as e:
                    event("refused: ValueError")
                    assert str(path) in str(e), f"the message names no file: {e}"
                    assert len(str(e)) < 2000, "the message is not one short line"
                    return
        event("recording")
        _check_recording(rec, path, content, suffix)


# --------------------------------------------------------------------------- corrupt files
def _npz_bytes(**arrays) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def _npy(shape, data: bytes, dtype="<f8") -> bytes:
    b = io.BytesIO()
    np.lib.format.write_array_header_1_0(b, {"descr": dtype, "fortran_order": False, "shape": shape})
    return b.getvalue() + data


def test_npz_corrupt_deflate(tmp_path):
    p = tmp_path / "r.npz"
    with zipfile.ZipFile(p, "w", compression=zipfile.ZIP_DEFLATED) as z:
        z.writestr("X.npy", _npy((10, 2), np.ones(20).tobytes()))
        z.writestr("U.npy", _npy((10, 2), np.ones(20).tobytes()))
    raw = bytearray(p.read_bytes())
    info = zipfile.ZipFile(p).getinfo("X.npy")
    name_len, extra_len = struct.unpack("<HH", raw[info.header_offset + 26 : info.header_offset + 30])
    start = info.header_offset + 30 + name_len + extra_len
    raw[start] = 0x07  # first deflate block: BFINAL=1, BTYPE=11 (reserved): "invalid block type"
    p.write_bytes(bytes(raw))
    with pytest.raises(ValueError, match=re.escape(str(p))):
        tc.read_recording(p)


@pytest.mark.parametrize("field", ["method", "encrypted"])
def test_npz_zip_flags(tmp_path, field):
    raw = bytearray(_npz_bytes(X=np.ones((4, 2)), U=np.ones((4, 2))))
    i = raw.find(b"PK\x01\x02")
    while i >= 0:
        if field == "method":
            raw[i + 10 : i + 12] = struct.pack("<H", 99)
        else:
            raw[i + 8] |= 1
        i = raw.find(b"PK\x01\x02", i + 4)
    p = tmp_path / "r.npz"
    p.write_bytes(bytes(raw))
    with pytest.raises(ValueError, match=re.escape(str(p))):
        tc.read_recording(p)


def test_npz_huge_header_shape(tmp_path):
    p = tmp_path / "r.npz"
    with zipfile.ZipFile(p, "w") as z:
        z.writestr("X.npy", _npy((10**13, 2), np.ones(20).tobytes()))
        z.writestr("U.npy", _npy((10, 2), np.ones(20).tobytes()))
    with pytest.raises(ValueError, match=re.escape(str(p))):
        tc.read_recording(p)


def test_csv_huge_column_index(tmp_path):
    p = tmp_path / "r.csv"
    p.write_text("x0,u0,x1000000\n1,2,3\n")
    with pytest.raises(ValueError, match=re.escape(str(p))) as e:
        tc.read_recording(p)
    assert len(str(e.value)) < 2000


@pytest.mark.parametrize("suffix", [".npz", ".csv"])
def test_groups_out_of_int64_range(tmp_path, suffix):
    p = tmp_path / f"r{suffix}"
    X, U, g = np.ones((3, 1)), np.arange(3.0)[:, None], np.array([1e300, 1.0, 2.0])
    if suffix == ".npz":
        np.savez(p, X=X, U=U, groups=g)
    else:
        p.write_text("x0,u0,group\n1,0,1e300\n1,1,1\n1,2,2\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        with pytest.raises(ValueError, match="groups"):
            tc.read_recording(p)


# --------------------------------------------------------------------------- hostile files
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
from io_limits import bomb_npz  # noqa: E402  (the crafted file the benchmark measures)


def _peak_mib(fn) -> float:
    """Peak memory that numpy and Python allocate in ``fn()`` (tracemalloc), in MiB."""
    import tracemalloc

    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1] / 2**20
    finally:
        tracemalloc.stop()


def test_npz_bomb_in_an_ignored_array_is_never_decompressed(tmp_path):
    """A 3 MB file with a 3 GiB array the reader does not use: read with little memory (every
    array was decompressed, 3 GB)."""
    p = tmp_path / "bomb.npz"
    bomb_npz(p, "junk")
    assert p.stat().st_size < 4e6
    rec = []
    assert _peak_mib(lambda: rec.append(tc.read_recording(p))) < 100
    assert rec[0].X.shape == (10, 2)


@pytest.mark.parametrize("key", ["X", "N"])
def test_npz_bomb_in_a_used_array_is_refused_from_its_header(tmp_path, key):
    """A used array that claims gigabytes from megabytes is refused before it is read, with
    the way to read it anyway."""
    p = tmp_path / "bomb.npz"
    bomb_npz(p, key)

    def read():
        with pytest.raises(ValueError, match=rf"array '{key}' claims 3072 MiB .* max_bytes="):
            tc.read_recording(p)

    assert _peak_mib(read) < 100


def test_npz_limit_can_be_raised(tmp_path):
    p = tmp_path / "r.npz"
    np.savez(p, X=np.zeros((3000, 2)), U=np.zeros((3000, 2)))  # stored, not compressed
    assert tc.read_recording(p).X.shape == (3000, 2)
    with pytest.raises(ValueError, match="refused above 0 MiB"):
        tc.read_recording(p, max_bytes=1000)
    assert tc.read_recording(p, max_bytes=48000).U.shape == (3000, 2)


def test_non_zip_npz_is_named_so(tmp_path):
    p = tmp_path / "r.npz"
    np.save(tmp_path / "plain.npy", np.zeros(3))
    p.write_bytes((tmp_path / "plain.npy").read_bytes())
    with pytest.raises(ValueError, match="not a .npz file") as e:
        tc.read_recording(p)
    assert "pickle" not in str(e.value)


def test_csv_header_check_is_linear_in_the_columns(tmp_path):
    """50 000 columns: the header checks (duplicates, unknown columns, x/u blocks) scale
    linearly (they took 37 s, quadratic); the timing is in results/io_limits.md."""
    n = 25_000
    p = tmp_path / "wide.csv"
    header = [f"x{i}" for i in range(n)] + [f"u{i}" for i in range(n)]
    p.write_text(",".join(header) + "\n" + ",".join(["1"] * (2 * n)) + "\n")
    with time_limit(15, "a 50k-column CSV"):
        rec = tc.read_recording(p)
    assert rec.X.shape == (1, n) and rec.U.shape == (1, n)
    p.write_text(",".join(header + ["x7"]) + "\n")
    with time_limit(15, "a 50k-column CSV"), pytest.raises(ValueError, match="duplicate column"):
        tc.read_recording(p)


@pytest.mark.parametrize("suffix", [".npz", ".csv"])
def test_group_labels_above_2_53_stay_distinct(tmp_path, suffix):
    """Integer labels that float64 would merge (2**53 and 2**53 + 1) stay two groups."""
    g = np.array([2**53, 2**53 + 1, 2**53 + 1, 2**62 + 7], dtype=np.int64)
    X, U = np.arange(8.0).reshape(4, 2), np.ones((4, 2))
    p = tmp_path / f"r{suffix}"
    if suffix == ".npz":
        np.savez(p, X=X, U=U, groups=g)
    else:
        tc.io.write_csv(p, X, U, g)
    rec = tc.read_recording(p)
    assert rec.groups.dtype == np.int64 and rec.groups.tolist() == g.tolist()


def test_float_group_labels_beyond_2_53_are_refused(tmp_path):
    p = tmp_path / "r.npz"
    np.savez(p, X=np.ones((2, 1)), U=np.ones((2, 1)), groups=np.array([2.0**60, 1.0]))
    with pytest.raises(ValueError, match="2\\*\\*53"):
        tc.read_recording(p)


def test_csv_byte_order_mark_and_semicolons(tmp_path):
    """A file saved as "CSV UTF-8" (byte-order mark) and a ``;``-separated one read."""
    p = tmp_path / "r.csv"
    p.write_bytes(b"\xef\xbb\xbfx0,u0,u1\n1,2,3\n4,5,6\n")
    rec = tc.read_recording(p)
    assert rec.X.tolist() == [[1.0], [4.0]] and rec.U.tolist() == [[2.0, 3.0], [5.0, 6.0]]
    p.write_text("x0;u0;group\n1;2;7\n3;4;8\n")
    rec = tc.read_recording(p)
    assert rec.U.tolist() == [[2.0], [4.0]] and rec.groups.tolist() == [7, 8]


@pytest.mark.parametrize("cell", ["1_000", "\u0661\u0662", "\uff11", "1e1_0"])
def test_csv_refuses_digit_separators_and_non_ascii_digits(tmp_path, cell):
    p = tmp_path / "r.csv"
    p.write_text(f"x0,u0\n1,2\n3,{cell}\n", encoding="utf-8")
    with pytest.raises(ValueError, match=r"line 3, column u0: not a number"):
        tc.read_recording(p)


def test_folders_and_pipes_are_named_so(tmp_path):
    with pytest.raises(ValueError, match="is a folder, not a data file"):
        tc.read_recording(tmp_path)
    fifo = tmp_path / "pipe.csv"
    os.mkfifo(fifo)
    with pytest.raises(ValueError, match="not a regular file"):
        tc.read_recording(fifo)  # refused before opening it (opening a FIFO would block)
    with pytest.raises(FileNotFoundError, match="no data file"):
        tc.read_recording(tmp_path / "none.csv")


def test_csv_columns_by_name_and_truth(tmp_path):
    """Own column names and ranges, ground-truth columns (pi, u_ns, u_ts, N row-major), other
    columns listed as not read; column options on an .npz are refused."""
    p = tmp_path / "r.csv"
    p.write_text(
        "t,a0,a1,b,pi0,pi1,N0_0,N0_1,N1_0,N1_1,extra\n"
        "0,1,2,3,0.5,0.25,1,0,0,0,9\n"
        "1,4,5,6,0.75,0.125,0,0,0,1,9\n"
    )
    rec = tc.read_recording(p, x_cols="a0:a1", u_cols=["b", "t"])
    assert rec.X.tolist() == [[1, 2], [4, 5]] and rec.U.tolist() == [[3, 0], [6, 1]]
    assert rec.truth["pi"].tolist() == [[0.5, 0.25], [0.75, 0.125]]
    assert rec.truth["N"].tolist() == [[[1, 0], [0, 0]], [[0, 0], [0, 1]]]
    assert rec.ignored == ["extra"]
    with pytest.raises(ValueError, match="named twice"):
        tc.read_recording(p, x_cols="a0:a1", u_cols="a1,b")
    with pytest.raises(ValueError, match="runs backwards"):
        tc.read_recording(p, x_cols="a1:a0", u_cols="b")
    q = tmp_path / "r.npz"
    np.savez(q, X=np.ones((3, 1)), U=np.ones((3, 1)))
    with pytest.raises(ValueError, match="name CSV columns"):
        tc.read_recording(q, x_cols="x0")


def test_recordings_and_system_data_save_as_npz(tmp_path):
    from torch_constraints.systems.planar_arm import PlanarArm

    a = PlanarArm().generate("xz", 3, 10, seed=0)
    a.to_npz(tmp_path / "arm.npz")
    rec = tc.read_recording(tmp_path / "arm.npz")
    assert np.array_equal(rec.X, a.X.numpy()) and rec.groups.tolist() == a.traj.tolist()
    assert np.array_equal(rec.truth["N"], a.N.numpy())
    rec.save(tmp_path / "again.npz")
    back = tc.read_recording(tmp_path / "again.npz")
    assert (
        np.array_equal(back.U, rec.U)
        and back.groups.dtype == np.int64
        and sorted(back.truth) == sorted(rec.truth)
    )


# ----------------------------------------------------------------------------- array-likes, pandas
def test_lists_are_arrays(xu):
    """Nested lists (and tuples) of numbers are arrays: the model of ``X.tolist()`` is the
    model of ``X``; ragged or mixed ones are refused, naming the argument."""
    X, U = xu
    a = tc.learn_constraints(X.tolist(), U.tolist(), ns_basis=4, constraint_basis=1)
    b = tc.learn_constraints(X, U, ns_basis=4, constraint_basis=1)
    assert torch.equal(a.projection(X), b.projection(X))
    assert torch.equal(a.projection(X.tolist()), b.projection(X))
    with pytest.raises(ValueError, match="X: not a rectangular array"):
        tc.learn_constraints([[0.0, 1.0], [2.0]], U)
    with pytest.raises(TypeError, match="X must hold numbers only"):
        tc.learn_constraints([[0.0, "a"], [None, 1.0]], U[:2])


def test_dataframes_with_column_names(tmp_path):
    """A pandas DataFrame is a recording as it comes: ``read_recording(df, x_cols=..,
    u_cols=.., group_col=..)`` chooses its columns as a CSV file's (ranges, other columns
    ignored, truth columns read) — the same Recording as the CSV of the same table; a frame
    passed straight to ``learn_constraints`` is its array."""
    pd = pytest.importorskip("pandas", reason="pandas is not installed (pip install pandas)")
    t = toy.generate("linear", 60, seed=0)[0]
    X, U, pi = t.X.numpy(), t.U.numpy(), t.pi.numpy()
    df = pd.DataFrame(
        {
            "time": np.arange(60) * 0.1,
            "q0": X[:, 0], "q1": X[:, 1], "dq0": U[:, 0], "dq1": U[:, 1],
            "pi0": pi[:, 0], "pi1": pi[:, 1], "trial": np.arange(60) // 10,
            "note": ["a"] * 60,
        }
    )  # fmt: skip
    rec = tc.io.read_recording(df, x_cols="q0:q1", u_cols=["dq0", "dq1"], group_col="trial")
    assert np.array_equal(rec.X, X) and np.array_equal(rec.U, U)
    assert np.array_equal(rec.groups, np.arange(60) // 10) and np.array_equal(rec.truth["pi"], pi)
    assert rec.ignored == ["time", "note"]
    df.to_csv(tmp_path / "t.csv", index=False)
    same = tc.io.read_recording(tmp_path / "t.csv", x_cols="q0:q1", u_cols=["dq0", "dq1"], group_col="trial")
    assert np.array_equal(same.X, rec.X) and np.array_equal(same.U, rec.U) and same.ignored == rec.ignored
    with pytest.raises(ValueError, match="DataFrame: column.*note.* not numeric"):
        tc.io.read_recording(df, x_cols=["q0", "note"], u_cols="dq0:dq1")
    with pytest.raises(ValueError, match="DataFrame: x_cols"):
        tc.io.read_recording(df, x_cols=["q9"], u_cols="dq0:dq1")
    m = tc.learn_constraints(df[["q0", "q1"]], df[["dq0", "dq1"]], ns_basis=4, constraint_basis=1)
    ref = tc.learn_constraints(X, U, ns_basis=4, constraint_basis=1)
    assert torch.equal(m.projection(X), ref.projection(X))
