"""Reading hostile recordings: memory and time, written to ``experiments/results/io_limits.md``.

(a) a 3 MB ``.npz`` whose array that the reader ignores claims 3 GiB of zeros (one deflated
block repeated): read with ``tc.read_recording`` and, for comparison, with
``np.load`` of every array (what the reader did before); (b) the same file with the 3 GiB in
``X``: refused from the array's header; (c) a CSV header of 5 000, 20 000 and 50 000 columns:
the header checks of ``read_recording`` (one data row), and the same with a duplicate column.
Each case runs in a fresh process for its peak RSS.

    python experiments/io_limits.py [--skip-np-load]
"""

from __future__ import annotations

import argparse
import io
import json
import os
import struct
import subprocess
import sys
import tempfile
import zlib
from pathlib import Path

import numpy as np
from _common import machine, parse_args, write


def _npy_header(shape: tuple[int, ...]) -> bytes:
    b = io.BytesIO()
    np.lib.format.write_array_header_1_0(b, {"descr": "<f8", "fortran_order": False, "shape": shape})
    return b.getvalue()


def _member(name: str, stream: bytes, crc: int, size: int, offset: int) -> tuple[bytes, bytes]:
    """A deflated zip member: ``(local header + data, central directory entry)``."""
    n = name.encode()
    sizes = (crc, len(stream), size, len(n))
    local = struct.pack("<IHHHHHIIIHH", 0x04034B50, 20, 0, 8, 0, 0x21, *sizes, 0)
    central = struct.pack("<IHHHHHHIIIHHHHHII", 0x02014B50, 20, 20, 0, 8, 0, 0x21, *sizes, *[0] * 5, offset)
    return local + n + stream, central + n


def bomb_npz(path: Path, huge: str, claimed_gib: float = 3.0) -> None:
    """An ``.npz`` of small ``X``, ``U`` (10 x 2; unless ``huge`` is one of them) and an array
    ``huge`` of ``claimed_gib`` GiB of zeros, deflated about 1000 : 1 (3 GiB: ~3 MB on disk).
    One compressed block of zeros is repeated: a full flush makes the blocks independent."""
    block_bytes = 1 << 24
    blocks = int(claimed_gib * 2**30) // block_bytes
    members = {k: _npy_header((10, 2)) + np.ones(20).tobytes() for k in ("X", "U") if k != huge}
    out, central = b"", b""
    for name, raw in members.items():
        c = zlib.compressobj(9, zlib.DEFLATED, -15)
        stream = c.compress(raw) + c.flush()
        data, cd = _member(f"{name}.npy", stream, zlib.crc32(raw), len(raw), len(out))
        out, central = out + data, central + cd
    head = _npy_header((blocks * block_bytes // 8,))
    c = zlib.compressobj(9, zlib.DEFLATED, -15)
    first = c.compress(head) + c.flush(zlib.Z_FULL_FLUSH)
    zeros = bytes(block_bytes)
    c = zlib.compressobj(9, zlib.DEFLATED, -15)
    block = c.compress(zeros) + c.flush(zlib.Z_FULL_FLUSH)
    crc = zlib.crc32(head)
    for _ in range(blocks):
        crc = zlib.crc32(zeros, crc)
    stream = first + block * blocks + zlib.compressobj(9, zlib.DEFLATED, -15).flush()
    data, cd = _member(f"{huge}.npy", stream, crc, len(head) + blocks * block_bytes, len(out))
    out, central = out + data, central + cd
    n = len(members) + 1
    end = struct.pack("<IHHHHIIH", 0x06054B50, 0, 0, n, n, len(central), len(out), 0)
    path.write_bytes(out + central + end)


_CHILD = r"""
import json, resource, sys, time
import numpy as np
import torch_constraints as tc
how, path = sys.argv[1], sys.argv[2]
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
t0 = time.perf_counter()
try:
    if how == "np.load":
        with np.load(path) as f:
            arrays = {k: f[k] for k in f.files}
    else:
        tc.read_recording(path)
    outcome = "read"
except ValueError as e:
    reason = str(e).split(": ", 1)[1]
    outcome = "refused: " + (reason if len(reason) <= 60 else reason[:60] + "…")
seconds = time.perf_counter() - t0
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(json.dumps({"seconds": seconds, "mib": (peak - base) / 1024, "outcome": outcome}))
"""


def measure(how: str, path: Path) -> dict:
    """Time and peak RSS growth (MiB) of reading ``path`` in a fresh process."""
    cmd = [sys.executable, "-c", _CHILD, how, str(path)]
    r = subprocess.run(cmd, capture_output=True, text=True, check=True)
    return json.loads(r.stdout.strip().splitlines()[-1])


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--skip-np-load", action="store_true", help="skip np.load of the 3 GiB array")
    args = parse_args(ap, argv, threads=1)
    rows = []
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        for huge in ("junk", "X"):
            p = d / f"bomb-{huge}.npz"
            bomb_npz(p, huge)
            mb = p.stat().st_size / 1e6
            hows = ["read_recording"] + ([] if args.skip_np_load or huge == "X" else ["np.load"])
            for how in hows:
                m = measure(how, p)
                rows.append((f"{mb:.1f} MB .npz, 3 GiB in `{huge}`", how, m))
                print(rows[-1], flush=True)
        for n in (5_000, 20_000, 50_000):
            for dup in (False, True):
                half = n // 2
                header = [f"x{i}" for i in range(half)] + [f"u{i}" for i in range(half)]
                header[-1] = "x0" if dup else header[-1]
                p = d / f"wide-{n}-{dup}.csv"
                p.write_text(",".join(header) + "\n" + ",".join(["1"] * n) + "\n")
                m = measure("read_recording", p)
                rows.append((f"CSV, {n:,} columns" + (", one duplicate" if dup else ""), "read_recording", m))
                print(rows[-1], flush=True)
    lines = [
        "# Reading hostile recordings",
        "",
        "Made by `python experiments/io_limits.py` (each case in a fresh process; peak RSS growth",
        "while reading). The previous reader decompressed every array of an `.npz` (as `np.load`",
        "of every key does) and checked a CSV header in time quadratic in its columns (5k / 20k /",
        "50k columns: 0.46 / 6 / 37 s, measured when the issue was filed).",
        "",
        "| file | reader | outcome | seconds | peak memory (MiB) |",
        "|---|---|---|---|---|",
    ]
    for what, how, m in rows:
        lines.append(f"| {what} | `{how}` | {m['outcome']} | {m['seconds']:.3f} | {m['mib']:.0f} |")
    lines.append("")
    lines.append(f"{os.cpu_count()} CPU cores ({machine()}); numpy {np.__version__}.")
    write("io_limits.md", "\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
