"""experiments/: the entry point run.py, the scripts' --results-dir, and the layout rules (one
shared module, no script imports another, the library imports nothing from experiments/)."""

from __future__ import annotations

import ast
import hashlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXPERIMENTS = ROOT / "experiments"
RUN = EXPERIMENTS / "run.py"
SHARED = {"_common"}  # the one module the scripts share
ARTEFACTS = ("table1", "fig4", "table2", "fig5", "ar10")
ABLATIONS = (
    "fig5_ensemble",
    "fig5_sensitivity",
    "learnt_policy",
    "local_spectrum",
    "refine_noise",
    "row_ridge",
    "rows_on_true_uns",
    "sinusoidal_span",
    "step1_budget",
    "table2_ensemble",
)
ENV = {**os.environ, "OMP_NUM_THREADS": "1"}


def run(*args, cwd=None, timeout=60, runner=RUN) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(runner), *map(str, args)],
        capture_output=True,
        text=True,
        env=ENV,
        cwd=cwd,
        timeout=timeout,
    )


def experiment_files() -> list[Path]:
    return sorted(EXPERIMENTS.rglob("*.py"))


def imported(path: Path) -> set[str]:
    """Top-level names of the modules ``path`` imports (anywhere in it, not only at the top)."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


def digest(folder: Path) -> dict[str, str]:
    return {
        p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir()) if p.is_file()
    }


# ----------------------------------------------------------------------------- layout
def test_layout():
    top = {p.stem for p in EXPERIMENTS.glob("*.py")}
    assert top == {*ARTEFACTS, "bench", "export_bench", "general", "io_limits", "run", "wiping", *SHARED}
    assert {p.stem for p in (EXPERIMENTS / "ablations").glob("*.py")} == set(ABLATIONS)
    readme = (EXPERIMENTS / "ablations" / "README.md").read_text(encoding="utf-8")
    for name in ABLATIONS:  # each named with its command and results file, kept in results/
        assert f"python experiments/ablations/{name}.py" in readme
        assert f"(../results/{name}.md)" in readme
        assert (EXPERIMENTS / "results" / f"{name}.md").is_file()


def test_no_script_imports_another_script():
    files = experiment_files()
    local = {p.stem for p in files}
    assert SHARED <= local
    for path in files:
        got = imported(path) & local
        assert got <= SHARED, f"{path.relative_to(ROOT)} imports {sorted(got - SHARED)}"
        assert not imported(path) & {"runpy", "importlib"}, f"{path.relative_to(ROOT)}: dynamic imports"
    for shared in SHARED:  # the shared module imports no script either
        assert not imported(EXPERIMENTS / f"{shared}.py") & local


def test_the_library_imports_nothing_from_experiments():
    local = {p.stem for p in experiment_files()} | {"experiments"}
    for path in sorted((ROOT / "torch_constraints").rglob("*.py")):
        assert not imported(path) & local, path
    cli = (ROOT / "torch_constraints" / "cli.py").read_text(encoding="utf-8")
    assert "experiments" not in cli and "reproduce" not in cli


# ----------------------------------------------------------------------------- run.py
def test_list():
    r = run("--list")
    assert r.returncode == 0, r.stderr
    listed = {line.split()[0] for line in r.stdout.splitlines() if line.startswith("  ")}
    assert listed == {*ARTEFACTS, "bench", "export_bench", "general", "io_limits", "wiping", *ABLATIONS}
    assert "[--quick: --trials 2]" in r.stdout


def test_run_errors():
    for args, fragment in (
        (["table3"], "no script 'table3'"),
        (["bench", "--quick"], "bench has no --quick smoke run"),
        (["all", "--", "--trials", "1"], "need one NAME"),
        (["fig4", "--", "--results-dir", "x"], "give --results-dir to run.py"),
        ([], "give a NAME"),
    ):
        r = run(*args)
        assert r.returncode == 2 and fragment in r.stderr, (args, r.stderr)


def test_every_script_takes_help_and_results_dir():
    """--help of every script, each run as from the shell, all in one process (one torch import)."""
    code = """\
import contextlib, io, json, runpy, sys
from pathlib import Path
sys.path.insert(0, sys.argv[1])
out = {}
for script in sys.argv[2:]:
    sys.argv, text = [script, "--help"], io.StringIO()
    try:
        with contextlib.redirect_stdout(text):
            runpy.run_path(script, run_name="__main__")
        code = "no exit"
    except SystemExit as e:
        code = e.code
    out[Path(script).stem] = [code, "--results-dir DIR" in text.getvalue() and "--threads" in text.getvalue()]
print(json.dumps(out))
"""
    scripts = [str(p) for p in experiment_files() if p.stem not in SHARED | {"run"}]
    r = subprocess.run(
        [sys.executable, "-c", code, str(EXPERIMENTS), *scripts],
        capture_output=True,
        text=True,
        env=ENV,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    got = json.loads(r.stdout.strip().splitlines()[-1])
    assert got == {Path(s).stem: [0, True] for s in scripts}


def test_quick_fig4_writes_to_results_dir_only(tmp_path):
    """fig4's smoke run (one trial): its files in --results-dir, experiments/results untouched."""
    committed = EXPERIMENTS / "results"
    before = digest(committed)
    out = tmp_path / "res"
    r = run("fig4", "--quick", "--results-dir", out, "--", "--trials", "1", cwd=tmp_path, timeout=300)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert sorted(p.name for p in out.iterdir()) == ["fig4.md", "fig4.png"]
    assert "over 1 trials" in (out / "fig4.md").read_text(encoding="utf-8")
    assert "== fig4: python experiments/fig4.py --trials 2 --trials 1 --results-dir" in r.stdout
    assert f"results written to {out.resolve()}" in r.stdout and "warning" not in r.stderr
    assert digest(committed) == before
    assert not (tmp_path / "runs").exists()


# --------------------------------------------------------------- run.py on stand-in scripts
FAKE_SCRIPT = """\
import sys
from pathlib import Path
args = sys.argv[1:]
exp = Path(__file__).resolve().parent
exp = exp.parent if exp.name == "ablations" else exp
folder = Path(args[args.index("--results-dir") + 1]) if "--results-dir" in args else exp / "results"
folder.mkdir(parents=True, exist_ok=True)
(folder / (Path(__file__).stem + ".md")).write_text(" ".join(args))
"""


@pytest.fixture
def fake(tmp_path):
    """A copy of run.py beside stand-in scripts that write their arguments to NAME.md."""
    exp = tmp_path / "repo" / "experiments"
    (exp / "ablations").mkdir(parents=True)
    shutil.copy(RUN, exp / "run.py")
    (exp / "_common.py").write_text("")
    for name in (*ARTEFACTS, "bench"):
        (exp / f"{name}.py").write_text(f'"""{name} stand-in."""\n' + FAKE_SCRIPT)
    (exp / "ablations" / "row_ridge.py").write_text('"""row_ridge stand-in."""\n' + FAKE_SCRIPT)
    work = tmp_path / "work"
    work.mkdir()
    return exp, work


def test_all_quick_goes_to_the_quick_folder(fake):
    exp, work = fake
    r = run("all", "--quick", cwd=work, runner=exp / "run.py")
    assert r.returncode == 0, r.stderr
    quick = work / "runs" / "reproduce-quick"
    got = {p.stem: p.read_text() for p in quick.glob("*.md")}
    tail = f"--results-dir {quick}"
    assert got == {
        "table1": f"--trials 2 {tail}",
        "fig4": f"--trials 2 {tail}",
        "table2": f"--trials 1 --batch 1 {tail}",
        "fig5": f"--quick {tail}",
        "ar10": f"--trials 1 --batch 1 --restarts 1 {tail}",
    }
    assert not (exp / "results").exists()
    assert f"results written to {quick}" in r.stdout


def test_plain_run_writes_the_committed_results(fake):
    exp, work = fake
    r = run("table1", "--", "--trials", "5", cwd=work, runner=exp / "run.py")
    assert r.returncode == 0, r.stderr
    assert (exp / "results" / "table1.md").read_text() == "--trials 5"
    r = run("row_ridge", cwd=work, runner=exp / "run.py")  # an ablation, by its name
    assert r.returncode == 0, r.stderr
    assert (exp / "results" / "row_ridge.md").read_text() == ""
    assert "== row_ridge: python experiments/ablations/row_ridge.py" in r.stdout


def test_a_failing_script_and_the_guard(fake):
    exp, work = fake
    (exp / "fig5.py").write_text("raise SystemExit(3)\n")
    r = run("fig5", "--quick", cwd=work, runner=exp / "run.py")
    assert r.returncode == 3 and "fig5 failed (exit status 3)" in r.stderr
    (exp / "fig4.py").write_text(  # ignores --results-dir
        "from pathlib import Path\nd = Path(__file__).parent / 'results'\n"
        "d.mkdir()\n(d / 'x.md').write_text('')\n"
    )
    r = run("fig4", "--quick", cwd=work, runner=exp / "run.py")
    assert r.returncode == 0 and "warning: x.md in" in r.stderr
