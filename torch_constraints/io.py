"""Reading recordings: ``.npz`` (arrays ``X``, ``U``, optional ``groups`` and ground truth
``N``, ``pi``, ``u_ns``, ``u_ts``; other arrays are ignored) or ``.csv`` (a header row, then
exactly the columns ``x0 … x{P-1}``, ``u0 … u{Q-1}`` and optionally ``group``, in any order).

A missing file raises ``FileNotFoundError``; every problem with a file's contents raises
``ValueError`` with a one-line reason naming the file, the array or column and, for
non-finite values, the first offending rows (CSV: line numbers of the file; npz: 0-based
row indices).
"""

from __future__ import annotations

import csv
import os
import re
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["Recording", "read_recording", "write_csv", "TRUTH_KEYS"]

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


def _read_npz(path: Path) -> dict:
    try:
        with np.load(path, allow_pickle=False) as f:
            return {k: f[k] for k in f.files}
    except (ValueError, OSError, zipfile.BadZipFile, EOFError) as e:
        _fail(path, f"not a readable .npz file ({type(e).__name__}: {e})")
    except MemoryError:
        _fail(path, "an array header claims more memory than this machine has (corrupt file?)")
    except Exception as e:  # zlib.error, NotImplementedError (zip flags), RuntimeError (encrypted)...
        _fail(path, f"not a readable .npz file ({type(e).__name__}: {e})")


def _column_block(path: Path, header: list[str], prefix: str) -> list[int]:
    pat = re.compile(rf"{prefix}(\d+)$")
    found = {int(m.group(1)): i for i, h in enumerate(header) if (m := pat.match(h))}
    if not found:
        _fail(path, f"no {prefix}0, {prefix}1, … columns (header: {', '.join(header)})")
    n = max(found) + 1
    if n > len(found):  # a gap: list a few (an index like x1000000 must not list them all)
        missing = [f"{prefix}{k}" for k in range(min(n, len(found) + 5)) if k not in found]
        more = "" if n <= len(found) + 5 else f", … (up to {prefix}{n - 1})"
        _fail(path, f"missing column(s) {', '.join(missing)}{more}")
    return [found[k] for k in range(n)]


def _lines(lines: list[int]) -> str:
    more = f" (+{len(lines) - 5} more)" if len(lines) > 5 else ""
    return ", ".join(map(str, lines[:5])) + more


def _read_csv(path: Path) -> dict:
    """Columns ``x*``, ``u*`` and ``group`` of a CSV file; errors name the file's line numbers."""
    rows, lines = [], []
    try:
        with open(path, newline="") as f:
            reader = csv.reader(f)
            for row in reader:
                if row and any(c.strip() for c in row):
                    rows.append(row)
                    lines.append(reader.line_num)
    except (OSError, UnicodeDecodeError, csv.Error) as e:
        _fail(path, f"not a readable CSV file ({type(e).__name__}: {e})")
    if not rows:
        _fail(path, "empty file (expected a header x0,…,u0,…)")
    header, body, body_lines = [h.strip() for h in rows[0]], rows[1:], lines[1:]
    dup = sorted({h for h in header if header.count(h) > 1})
    if dup:
        _fail(path, f"duplicate column(s) {', '.join(dup)}")
    xi, ui = _column_block(path, header, "x"), _column_block(path, header, "u")
    gi = [header.index("group")] if "group" in header else []
    used = xi + ui + gi
    unknown = [h for i, h in enumerate(header) if i not in used]
    if unknown:
        _fail(
            path,
            f"unknown column(s) {', '.join(map(repr, unknown))} (expected x0…, u0…, optional group)",
        )
    if not body:
        _fail(path, "no data rows after the header")
    data = np.empty((len(body), len(used)))
    for r, (row, ln) in enumerate(zip(body, body_lines, strict=True)):
        if len(row) != len(header):
            _fail(path, f"line {ln} has {len(row)} fields, the header has {len(header)}")
        for j, c in enumerate(used):
            try:
                data[r, j] = float(row[c])
            except ValueError:
                _fail(path, f"line {ln}, column {header[c]}: not a number: {row[c]!r}")
    bad = ~np.isfinite(data)
    if bad.any():
        rr = np.flatnonzero(bad.any(1))
        r0, c0 = rr[0], used[np.flatnonzero(bad[rr[0]])[0]]
        _fail(
            path,
            f"NaN/Inf in {len(rr)} row(s), at line(s) {_lines([body_lines[i] for i in rr])} "
            f"(first: line {body_lines[r0]}, column {header[c0]} = {body[r0][c0].strip()!r})",
        )
    nx, nu = len(xi), len(ui)
    out = {"X": data[:, :nx], "U": data[:, nx : nx + nu]}
    if gi:
        out["groups"] = data[:, -1]
    return out


def read_recording(path: str | os.PathLike) -> Recording:
    """Read and check a recording (see the module docstring for the formats)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no data file at {path}")
    suffix = path.suffix.lower()
    if suffix == ".npz":
        raw = _read_npz(path)
    elif suffix == ".csv":
        raw = _read_csv(path)
    else:
        _fail(path, f"unknown data format {suffix!r} (expected .npz or .csv)")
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
    groups = None
    if "groups" in raw:
        g = np.asarray(raw["groups"])
        if g.shape != (N,):
            _fail(path, f"groups must have shape ({N},), got {g.shape}")
        gf = _numeric(path, "groups", g)
        if not np.isfinite(gf).all() or (gf != np.round(gf)).any() or (np.abs(gf) > 2.0**62).any():
            _fail(path, "groups must hold integer labels (|label| <= 2**62)")
        groups = gf.astype(np.int64)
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
    return Recording(X, U, groups, truth)


def write_csv(path: str | os.PathLike, X, U, groups=None) -> None:
    """Write ``X``, ``U`` (and ``groups``) in the CSV layout :func:`read_recording` reads."""
    X, U = np.asarray(X, dtype=np.float64), np.asarray(U, dtype=np.float64)
    header = [f"x{i}" for i in range(X.shape[1])] + [f"u{i}" for i in range(U.shape[1])]
    cols = [X, U]
    if groups is not None:
        header.append("group")
        cols.append(np.asarray(groups, dtype=np.float64)[:, None])
    data = np.concatenate(cols, 1)
    fmt = ["%.17g"] * (X.shape[1] + U.shape[1]) + (["%d"] if groups is not None else [])
    np.savetxt(path, data, delimiter=",", header=",".join(header), comments="", fmt=fmt)
