"""Reading recordings: ``.npz`` (arrays ``X``, ``U``, optional ``groups`` and ground truth
``N``, ``pi``, ``u_ns``, ``u_ts``; other arrays are not read) or ``.csv`` (a header row; the
columns ``x0 … x{P-1}``, ``u0 … u{Q-1}`` and optionally ``group`` in any order, or the ones
``x_cols``, ``u_cols``, ``group_col`` name; ground truth ``pi0…``, ``u_ns0…``, ``u_ts0…``,
``N0_0…``; other columns are not read and listed in ``Recording.ignored``).

A missing file raises ``FileNotFoundError``; every problem with a file's contents raises
``ValueError`` with a one-line reason naming the file, the array or column and, for
non-finite values, the first offending rows (CSV: line numbers of the file; npz: 0-based
row indices).
"""

from __future__ import annotations

import csv
import io
import math
import os
import re
import zipfile
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ._files import atomic_write

__all__ = ["Recording", "read_recording", "write_csv", "write_npz", "TRUTH_KEYS"]

#: Optional ground-truth arrays of an ``.npz`` recording and their shapes.
TRUTH_KEYS = {"N": "(N, Q, Q)", "pi": "(N, Q)", "u_ns": "(N, Q)", "u_ts": "(N, Q)"}


@dataclass
class Recording:
    """States ``X (N, P)`` and actions ``U (N, Q)`` (float64), optional ``groups (N,)`` (e.g.
    the trajectory of each sample) and ``truth``: any of ``N``, ``pi``, ``u_ns``, ``u_ts``."""

    X: np.ndarray
    U: np.ndarray
    groups: np.ndarray | None = None
    truth: dict = field(default_factory=dict)
    #: CSV columns that were not read (named in a note by ``torch-constraints fit``)
    ignored: list = field(default_factory=list)

    def save(self, path: str | os.PathLike) -> None:
        """Write the recording as an ``.npz`` (:func:`write_npz`)."""
        write_npz(path, self.X, self.U, self.groups, **self.truth)


def _fail(path: Path, msg: str):
    raise ValueError(f"{path}: {msg}")


def _bad_rows(path: Path, name: str, A: np.ndarray) -> None:
    bad = ~np.isfinite(A.reshape(A.shape[0], -1)).all(1) if A.ndim > 1 else ~np.isfinite(A)
    if bad.any():
        rows = np.flatnonzero(bad).tolist()
        _fail(path, f"{name} has NaN/Inf in {len(rows)} row(s), at index(es) {_lines(rows)} (0-based)")


def _numeric(path: Path, name: str, A) -> np.ndarray:
    A = np.asarray(A)
    if A.dtype == object or not (np.issubdtype(A.dtype, np.number) or A.dtype == bool):
        _fail(path, f"{name} must be numeric, got dtype {A.dtype}")
    if np.iscomplexobj(A):
        _fail(path, f"{name} must be real, got dtype {A.dtype}")
    return A.astype(np.float64)


#: arrays of an ``.npz`` recording that are read (the others are not decompressed)
_NPZ_KEYS = ("X", "U", "groups", *TRUTH_KEYS)
#: an array may claim this many bytes whatever its compressed size ...
NPZ_MIN_LIMIT = 64 * 2**20
#: ... and above that at most this many times its compressed size (float data compresses a
#: few times at most; a crafted file claims gigabytes from a few megabytes)
NPZ_MAX_RATIO = 20


def _read_npz(path: Path, max_bytes: int | None = None) -> dict:
    """The arrays of :data:`_NPZ_KEYS` in ``path``. Each array's size is read from its header
    and checked before the array is: at most ``max_bytes``, by default the larger of
    :data:`NPZ_MIN_LIMIT` and :data:`NPZ_MAX_RATIO` times its compressed size."""
    from numpy.lib import format as npy

    try:
        with zipfile.ZipFile(path) as z:
            infos = {i.filename[:-4]: i for i in z.infolist() if i.filename.endswith(".npy")}
            out = {}
            for k in _NPZ_KEYS:
                if k not in infos:
                    continue
                info = infos[k]
                with z.open(info) as f:
                    version = npy.read_magic(f)
                    read = npy.read_array_header_1_0 if version == (1, 0) else npy.read_array_header_2_0
                    shape, _, dtype = read(f)
                if dtype.hasobject:
                    _fail(path, f"array {k!r} holds Python objects (refused: never unpickled)")
                size = math.prod(shape) * dtype.itemsize
                limit = (
                    max_bytes
                    if max_bytes is not None
                    else max(NPZ_MIN_LIMIT, NPZ_MAX_RATIO * info.compress_size)
                )
                if size > limit:
                    _fail(
                        path,
                        f"array {k!r} claims {size / 2**20:.0f} MiB {tuple(shape)} from "
                        f"{info.compress_size / 2**20:.1f} MiB stored; refused above "
                        f"{limit / 2**20:.0f} MiB (a corrupt or crafted file? read_recording(..., "
                        "max_bytes=) raises the limit)",
                    )
                with z.open(info) as f:
                    out[k] = npy.read_array(f, allow_pickle=False)
            return out
    except zipfile.BadZipFile:
        _fail(path, "not a .npz file (an .npz is a zip archive of .npy arrays, as numpy.savez writes)")
    except (ValueError, OSError, EOFError) as e:
        if str(path) in str(e):
            raise
        _fail(path, f"not a readable .npz file ({type(e).__name__}: {e})")
    except MemoryError:
        _fail(path, "an array header claims more memory than this machine has (corrupt file?)")
    except Exception as e:  # zlib.error, NotImplementedError (zip flags), RuntimeError (encrypted)...
        _fail(path, f"not a readable .npz file ({type(e).__name__}: {e})")


def _column_block(path: Path, header: list[str], prefix: str) -> list[int]:
    pat = re.compile(rf"{prefix}(\d+)$", re.ASCII)
    found = {int(m.group(1)): i for i, h in enumerate(header) if (m := pat.match(h))}
    if not found:
        _fail(path, f"no {prefix}0, {prefix}1, … columns (header: {_few(header)})")
    n = max(found) + 1
    if n > len(found):  # a gap: list a few (an index like x1000000 must not list them all)
        missing = [f"{prefix}{k}" for k in range(min(n, len(found) + 5)) if k not in found]
        more = "" if n <= len(found) + 5 else f", … (up to {prefix}{n - 1})"
        _fail(path, f"missing column(s) {', '.join(missing)}{more}")
    return [found[k] for k in range(n)]


def _few(names: list[str], k: int = 8) -> str:
    more = f", … ({len(names)} in all)" if len(names) > k else ""
    return ", ".join(map(repr, names[:k])) + more


def _lines(lines: list[int]) -> str:
    more = f" (+{len(lines) - 5} more)" if len(lines) > 5 else ""
    return ", ".join(map(str, lines[:5])) + more


def _number(cell: str) -> float:
    """A CSV cell as a float: Python's ``float`` syntax in ASCII, without ``_`` separators
    (``float`` also takes ``1_000`` and non-ASCII digits, which a recording should not hold)."""
    if "_" in cell or not cell.isascii():
        raise ValueError(cell)
    return float(cell)


def _label(cell: str) -> int:
    """A group label, exactly: an integer, or a float with an integer value up to 2**53."""
    c = cell.strip()
    if "_" in c or not c.isascii():
        raise ValueError(cell)
    try:
        return int(c)
    except ValueError:
        v = float(c)
        if not (math.isfinite(v) and v == round(v) and abs(v) <= 2.0**53):
            raise ValueError(cell) from None
        return int(v)


def _columns(path: Path, header: list[str], spec, what: str) -> list[int]:
    """Indices of the columns ``spec`` names: a list of names, or a string of names and
    ranges separated by commas (``"q0:q6"`` is ``q0, q1, …, q6``)."""
    names: list[str] = []
    items = spec.split(",") if isinstance(spec, str) else list(spec)
    for item in items:
        item = str(item).strip()
        m = re.fullmatch(r"(\w*?)(\d+):(\w*?)(\d+)", item, re.ASCII)
        if m and m.group(1) == m.group(3):
            a, b = int(m.group(2)), int(m.group(4))
            if b < a:
                _fail(path, f"{what} range {item!r} runs backwards")
            names += [f"{m.group(1)}{k}" for k in range(a, b + 1)]
        elif item:
            names.append(item)
    if not names:
        _fail(path, f"{what} names no columns")
    where = {h: i for i, h in enumerate(header)}
    missing = [n for n in names if n not in where]
    if missing:
        _fail(path, f"{what}: no column(s) {_few(missing)} (header: {_few(header)})")
    return [where[n] for n in names]


def _truth_columns(header: list[str], Q: int) -> dict[str, list[int]]:
    """Ground-truth blocks present in full: ``pi0…``, ``u_ns0…``, ``u_ts0…`` (``Q`` each) and
    ``N0_0 … N{Q-1}_{Q-1}`` (row-major)."""
    where = {h: i for i, h in enumerate(header)}
    out = {}
    for k in ("pi", "u_ns", "u_ts"):
        if f"{k}0" in where:  # (a header of 50 000 columns has none: nothing built)
            names = [f"{k}{i}" for i in range(Q)]
            if all(n in where for n in names):
                out[k] = [where[n] for n in names]
    if "N0_0" in where and Q * Q <= len(header):
        names = [f"N{i}_{j}" for i in range(Q) for j in range(Q)]
        if all(n in where for n in names):
            out["N"] = [where[n] for n in names]
    return out


def _select_columns(path, header: list[str], x_cols, u_cols, group_col):
    """The columns of a table to read (CSV header or DataFrame): ``(xi, ui, gi, gname, truth,
    used, ignored)`` — indices of the states, actions, group labels (``None``), the label
    column's name, the ground-truth columns, every numeric column read, the names not read."""
    dup = sorted(h for h, c in Counter(header).items() if c > 1)
    if dup:
        _fail(path, f"duplicate column(s) {_few(dup)}")
    xi = _column_block(path, header, "x") if x_cols is None else _columns(path, header, x_cols, "x_cols")
    ui = _column_block(path, header, "u") if u_cols is None else _columns(path, header, u_cols, "u_cols")
    if group_col is not None and group_col not in header:
        _fail(path, f"group_col: no column {group_col!r} (header: {_few(header)})")
    gname = group_col if group_col is not None else ("group" if "group" in header else None)
    gi = header.index(gname) if gname is not None else None
    both = set(xi) & set(ui) | ({gi} & (set(xi) | set(ui)) if gi is not None else set())
    if both:
        _fail(path, f"column(s) {_few([header[i] for i in sorted(both)])} named twice (x, u or group)")
    truth = _truth_columns(header, len(ui))
    used = xi + ui + [c for cols in truth.values() for c in cols]
    taken = set(used) | ({gi} if gi is not None else set())
    ignored = [h for i, h in enumerate(header) if i not in taken]
    return xi, ui, gi, gname, truth, used, ignored


def _read_frame(frame, x_cols=None, u_cols=None, group_col: str | None = None) -> dict:
    """The columns of a pandas ``DataFrame`` (or any table with ``columns`` and
    ``to_numpy``), chosen as in a CSV file (:func:`_read_csv`)."""
    where = "DataFrame"
    header = [str(c) for c in frame.columns]
    xi, ui, gi, gname, truth, used, ignored = _select_columns(where, header, x_cols, u_cols, group_col)
    if len(frame) == 0:
        _fail(where, "no rows")
    table = frame.iloc[:, used]
    kinds = [str(t) for t in table.dtypes]
    numeric = [getattr(t, "kind", "O") in "biuf" for t in table.dtypes]  # pandas' own dtypes too
    bad = [header[c] for c, ok in zip(used, numeric, strict=True) if not ok]
    if bad:
        _fail(where, f"column(s) {_few(bad)} are not numeric (dtypes {_few(kinds)})")
    out = _arrays(table.to_numpy(dtype=np.float64), len(xi), len(ui), truth, ignored)
    if gi is not None:
        out["groups"] = frame.iloc[:, gi].to_numpy()
    return out


def _arrays(data: np.ndarray, nx: int, nu: int, truth: dict, ignored: list[str]) -> dict:
    """The columns read, ``data (N, nx + nu + truth)``, as the arrays of a recording."""
    out = {"X": data[:, :nx], "U": data[:, nx : nx + nu], "ignored": ignored}
    at = nx + nu
    for k, cols in truth.items():
        block = data[:, at : at + len(cols)]
        out[k] = block.reshape(-1, nu, nu) if k == "N" else block
        at += len(cols)
    return out


def _read_csv(path: Path, x_cols=None, u_cols=None, group_col: str | None = None) -> dict:
    """Columns of a CSV file (``,`` or ``;`` separated, a UTF-8 byte-order mark allowed): the
    states ``x_cols`` (default ``x0, x1, …``), actions ``u_cols`` (default ``u0, …``), labels
    ``group_col`` (default ``group`` where present) and ground truth (``pi0…``, ``u_ns0…``,
    ``u_ts0…``, ``N0_0…``); other columns are not read and listed as ``ignored``. Errors name
    the file's line numbers."""
    rows, lines = [], []
    try:
        with open(path, newline="", encoding="utf-8-sig") as f:
            first = f.readline()
            delimiter = ";" if ";" in first and "," not in first else ","
            f.seek(0)  # (utf-8-sig drops the byte-order mark again)
            reader = csv.reader(f, delimiter=delimiter)
            for row in reader:
                if row and any(c.strip() for c in row):
                    rows.append(row)
                    lines.append(reader.line_num)
    except (OSError, UnicodeDecodeError, csv.Error) as e:
        _fail(path, f"not a readable CSV file ({type(e).__name__}: {e})")
    if not rows:
        _fail(path, "empty file (expected a header x0,…,u0,…)")
    header, body, body_lines = [h.strip() for h in rows[0]], rows[1:], lines[1:]
    xi, ui, gi, gname, truth, used, ignored = _select_columns(path, header, x_cols, u_cols, group_col)
    if not body:
        _fail(path, "no data rows after the header")
    data = np.empty((len(body), len(used)))
    labels = np.empty(len(body), dtype=np.int64) if gi is not None else None
    for r, (row, ln) in enumerate(zip(body, body_lines, strict=True)):
        if len(row) != len(header):
            _fail(path, f"line {ln} has {len(row)} fields, the header has {len(header)}")
        for j, c in enumerate(used):
            try:
                data[r, j] = _number(row[c])
            except ValueError:
                _fail(path, f"line {ln}, column {header[c]}: not a number: {row[c]!r}")
        if labels is not None:
            try:
                v = _label(row[gi])
                if not -(2**63) <= v < 2**63:
                    raise ValueError(row[gi])
                labels[r] = v
            except ValueError:
                _fail(path, f"line {ln}, column {gname}: not an integer label: {row[gi]!r}")
    bad = ~np.isfinite(data)
    if bad.any():
        rr = np.flatnonzero(bad.any(1))
        r0, c0 = rr[0], used[np.flatnonzero(bad[rr[0]])[0]]
        _fail(
            path,
            f"NaN/Inf in {len(rr)} row(s), at line(s) {_lines([body_lines[i] for i in rr])} "
            f"(first: line {body_lines[r0]}, column {header[c0]} = {body[r0][c0].strip()!r})",
        )
    out = _arrays(data, len(xi), len(ui), truth, ignored)
    if labels is not None:
        out["groups"] = labels
    return out


def _groups(path: Path, g: np.ndarray, N: int) -> np.ndarray:
    """Group labels as exact int64: integer arrays as they are, float arrays only with integer
    values up to 2**53 (beyond, float64 has merged distinct labels already)."""
    if g.shape != (N,):
        _fail(path, f"groups must have shape ({N},), got {g.shape}")
    if g.dtype == bool or np.issubdtype(g.dtype, np.integer):
        if g.dtype == np.uint64 and g.size and int(g.max()) >= 2**63:
            _fail(path, "groups must hold integer labels below 2**63")
        return g.astype(np.int64)
    gf = _numeric(path, "groups", g)
    if not np.isfinite(gf).all() or (gf != np.round(gf)).any() or (np.abs(gf) > 2.0**53).any():
        _fail(
            path,
            "groups must hold integer labels (as floats: values up to 2**53; store larger as integers)",
        )
    return gf.astype(np.int64)


def read_recording(
    path: str | os.PathLike | Any,
    max_bytes: int | None = None,
    x_cols=None,
    u_cols=None,
    group_col: str | None = None,
) -> Recording:
    """Read and check a recording (see the module docstring for the formats). ``max_bytes``:
    the most memory one ``.npz`` array may claim (default: :func:`_read_npz`'s limit, which
    refuses decompression bombs). CSV only: ``x_cols``, ``u_cols`` (lists of names, or strings
    such as ``"q0:q6"`` or ``"a,b,c"``) and ``group_col`` name the columns to read instead of
    ``x0…``, ``u0…``, ``group``; other columns are listed in ``Recording.ignored``.
    ``path`` may also be a pandas ``DataFrame``, whose columns are chosen as a CSV file's."""
    if hasattr(path, "columns") and hasattr(path, "to_numpy"):  # a pandas DataFrame
        return _recording("DataFrame", _read_frame(path, x_cols, u_cols, group_col))
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no data file at {path}")
    if not path.is_file():
        kind = "a folder" if path.is_dir() else "not a regular file (a pipe or device?)"
        _fail(path, f"is {kind}, not a data file")
    suffix = path.suffix.lower()
    if suffix == ".npz":
        if (x_cols, u_cols, group_col) != (None, None, None):
            _fail(path, "x_cols, u_cols and group_col name CSV columns; an .npz has arrays X, U, groups")
        raw = _read_npz(path, max_bytes)
    elif suffix == ".csv":
        raw = _read_csv(path, x_cols, u_cols, group_col)
    else:
        _fail(path, f"unknown data format {suffix!r} (expected .npz or .csv)")
    return _recording(path, raw)


def _recording(path, raw: dict) -> Recording:
    """The checked :class:`Recording` of the arrays ``raw`` read from ``path``."""
    for k in ("X", "U"):
        if k not in raw:
            _fail(path, f"missing array {k!r} (found: {', '.join(sorted(raw)) or 'none'})")
    X, U = _numeric(path, "X", raw["X"]), _numeric(path, "U", raw["U"])
    for k, A in (("X", X), ("U", U)):
        if A.ndim != 2 or A.shape[0] == 0 or A.shape[1] == 0:
            _fail(path, f"{k} must be a non-empty 2-D array (N, ·), got shape {A.shape}")
    if X.shape[0] != U.shape[0]:
        _fail(path, f"X has {X.shape[0]} rows but U has {U.shape[0]}")
    _bad_rows(path, "X", X)
    _bad_rows(path, "U", U)
    N, Q = U.shape
    groups = _groups(path, np.asarray(raw["groups"]), N) if "groups" in raw else None
    truth = {}
    for k, shape in TRUTH_KEYS.items():
        if k not in raw:
            continue
        A = _numeric(path, k, raw[k])
        want = (N, Q, Q) if k == "N" else (N, Q)
        if A.shape != want:
            _fail(path, f"{k} must have shape {shape} = {want}, got {A.shape}")
        _bad_rows(path, k, A)
        truth[k] = A
    return Recording(X, U, groups, truth, list(raw.get("ignored", [])))


def write_csv(path: str | os.PathLike, X, U, groups=None) -> None:
    """Write ``X``, ``U`` (and integer ``groups``, exactly) in the CSV layout
    :func:`read_recording` reads, atomically."""
    X, U = np.asarray(X, dtype=np.float64), np.asarray(U, dtype=np.float64)
    header = [f"x{i}" for i in range(X.shape[1])] + [f"u{i}" for i in range(U.shape[1])]
    labels = None
    if groups is not None:
        header.append("group")
        labels = _groups(Path(path), np.asarray(groups), X.shape[0]).tolist()
    buf = io.StringIO()
    buf.write(",".join(header) + "\n")
    for n, row in enumerate(np.concatenate([X, U], 1).tolist()):
        cells = [repr(v) for v in row] + ([str(labels[n])] if labels is not None else [])
        buf.write(",".join(cells) + "\n")
    text = buf.getvalue().encode()
    atomic_write(path, lambda f: f.write(text))


def write_npz(path: str | os.PathLike, X, U, groups=None, **truth) -> None:
    """Write ``X (N, P)``, ``U (N, Q)`` (float64), integer ``groups (N,)`` and ground truth
    (:data:`TRUTH_KEYS`) as an ``.npz`` recording that :func:`read_recording` reads, atomically."""
    unknown = sorted(set(truth) - set(TRUTH_KEYS))
    if unknown:
        raise ValueError(f"unknown ground-truth array(s) {unknown}: expected {', '.join(TRUTH_KEYS)}")
    arrays = {"X": _as_array(X), "U": _as_array(U)}
    if groups is not None:
        arrays["groups"] = np.asarray(_as_array(groups, float_=False)).astype(np.int64)
    arrays.update({k: _as_array(v) for k, v in truth.items() if v is not None})
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    data = buf.getvalue()
    atomic_write(path, lambda f: f.write(data))


def _as_array(A, float_: bool = True) -> np.ndarray:
    """A tensor (any device) or array-like as a numpy array (float64 unless ``float_=False``)."""
    if hasattr(A, "detach"):
        A = A.detach().cpu().numpy()
    A = np.asarray(A)
    return A.astype(np.float64) if float_ else A
