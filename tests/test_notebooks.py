"""The tutorial notebooks (``notebooks/0*.ipynb``) match their sources and execute without error.

The source of each notebook is ``notebooks/NN_name.py`` in jupytext's percent format, paired with
the committed ``NN_name.ipynb``; ``python notebooks/build.py`` writes and executes the notebooks.
The committed notebooks are checked against their sources (cell types and sources) and for stored
outputs. Each notebook is then copied to ``tmp_path`` with its outputs cleared and executed there by
``nbclient`` in a fresh kernel whose working directory is ``notebooks/`` (the notebooks use relative
paths such as ``../urdf/planar_3link.urdf`` and write into ``notebooks/runs/``, which git ignores),
with one torch thread (``OMP_NUM_THREADS=1``). Execution times are printed (``pytest -s`` or
``-rA``); each notebook is meant to run in under 60 s on a 2-core CPU.
"""

from __future__ import annotations

import time
from pathlib import Path

import pytest

jupytext = pytest.importorskip("jupytext")
nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")

NB_DIR = Path(__file__).resolve().parents[1] / "notebooks"
NAMES = ("01_quickstart_toy", "02_three_link_arm", "03_ar10_hand", "04_your_own_data", "05_kuka_wiping")
#: notebooks that read a robot of pybullet_data (the optional extra "robots")
NEEDS_PYBULLET = ("05_kuka_wiping",)
#: per cell; the notebooks take well under a minute in all on a 2-core CPU
CELL_TIMEOUT = 240


def test_the_notebooks_and_their_sources_exist():
    assert sorted(p.stem for p in NB_DIR.glob("[0-9][0-9]_*.ipynb")) == list(NAMES)
    assert sorted(p.stem for p in NB_DIR.glob("[0-9][0-9]_*.py")) == list(NAMES)


@pytest.mark.parametrize("name", NAMES)
def test_committed_notebook_matches_source_and_has_outputs(name):
    nb = nbformat.read(NB_DIR / f"{name}.ipynb", as_version=4)
    nbformat.validate(nb)
    source = jupytext.read(NB_DIR / f"{name}.py")
    for meta in (source.metadata, nb.metadata):  # paired both ways: Jupyter+jupytext saves both files
        assert meta.get("jupytext", {}).get("formats") == "ipynb,py:percent"
    assert [(c.cell_type, c.source) for c in nb.cells] == [(c.cell_type, c.source) for c in source.cells], (
        f"{name}.ipynb differs from notebooks/{name}.py: run `python notebooks/build.py {name[:2]}`"
    )
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert all(c.execution_count is not None for c in code), f"{name}.ipynb is not fully executed"
    outputs = [o for c in code for o in c.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    assert any(o.output_type == "display_data" and "image/png" in o.data for o in outputs), "no figure"
    assert (NB_DIR / f"{name}.ipynb").stat().st_size < 1_000_000


@pytest.mark.parametrize("name", NAMES)
def test_notebook_executes(name, tmp_path, monkeypatch):
    if name in NEEDS_PYBULLET:
        pytest.importorskip(
            "pybullet_data", reason='the KUKA iiwa comes with pybullet: pip install -e ".[robots]"'
        )
    monkeypatch.setenv("OMP_NUM_THREADS", "1")  # inherited by the kernel
    copy = tmp_path / f"{name}.ipynb"
    copy.write_bytes((NB_DIR / f"{name}.ipynb").read_bytes())
    nb = nbformat.read(copy, as_version=4)
    for cell in nb.cells:
        if cell.cell_type == "code":
            cell.outputs, cell.execution_count = [], None
    client = nbclient.NotebookClient(
        nb,
        timeout=CELL_TIMEOUT,
        kernel_name="python3",
        resources={"metadata": {"path": str(NB_DIR)}},
        record_timing=False,
    )
    t0 = time.perf_counter()
    client.execute()  # raises CellExecutionError (with the traceback) if a cell fails
    seconds = time.perf_counter() - t0
    nbformat.write(nb, copy)
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs if o.output_type == "error"]
    assert not errors
    print(f"\n{name}: executed in {seconds:.1f} s")
