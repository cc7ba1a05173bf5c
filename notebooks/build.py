"""Write the tutorial notebooks of ``notebooks/`` from their jupytext sources and execute them.

    python notebooks/build.py              # all of them: .py -> .ipynb, execute, save with outputs
    python notebooks/build.py 02 03        # only the notebooks whose names start with these
    python notebooks/build.py --no-execute # write the .ipynb without outputs

The source of ``NN_name.ipynb`` is ``NN_name.py`` in jupytext's percent format (``# %%`` cells; the
header pairs the two): edit the ``.py`` (or the notebook in Jupyter with jupytext installed, which
saves both). Each notebook is executed with ``nbclient`` in ``notebooks/`` (its working directory)
with one torch thread (``OMP_NUM_THREADS=1``, set here for the kernel unless already set) and saved
with outputs. Each must run in under 60 s on a 2-core CPU; the time of each is printed.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import jupytext
import nbformat
from nbclient import NotebookClient

HERE = Path(__file__).resolve().parent
SOURCES = sorted(HERE.glob("[0-9][0-9]_*.py"))


def read(source: Path) -> nbformat.NotebookNode:
    """The notebook of a jupytext source, without outputs, with stable cell ids."""
    nb = jupytext.read(source)
    for i, cell in enumerate(nb.cells):  # rebuilding changes only outputs
        cell.id = f"cell-{i:02d}"
    return nb


def execute(nb: nbformat.NotebookNode, cwd: Path = HERE, timeout: int = 300) -> float:
    """Execute ``nb`` in place (kernel working directory ``cwd``); returns seconds."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    client = NotebookClient(
        nb,
        timeout=timeout,
        kernel_name="python3",
        resources={"metadata": {"path": str(cwd)}},
        record_timing=False,
    )
    t0 = time.perf_counter()
    client.execute()
    return time.perf_counter() - t0


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("only", nargs="*", help="name prefixes of the notebooks to build (default: all)")
    ap.add_argument("--no-execute", action="store_true", help="write the notebooks without outputs")
    args = ap.parse_args(argv)
    for source in SOURCES:
        if args.only and not any(source.stem.startswith(p) for p in args.only):
            continue
        nb = read(source)
        if not args.no_execute:
            secs = execute(nb)
            print(f"{source.stem}: executed in {secs:.1f} s", flush=True)
        nbformat.validate(nb)
        path = source.with_suffix(".ipynb")
        jupytext.write(nb, path)
        print(f"wrote {path.relative_to(HERE.parent)} ({path.stat().st_size / 1024:.0f} KiB)", flush=True)


if __name__ == "__main__":
    sys.exit(main())
