"""The package stands without the repository: a wheel built by ``pip wheel`` carries the URDFs
(package data ``torch_constraints.urdf``), and, installed non-editable into a fresh virtual
environment, runs the README's quick start, both URDF-based systems and the command line from a
working directory outside the checkout.

The fresh environment gets the dependencies (torch, ...) of the running one through a ``.pth``
file naming its site-packages directories, written after the wheel is installed; the directories
such a line adds do not have their own ``.pth`` files processed, so the running environment's
editable install of torch_constraints stays out (asserted: the package is imported from the fresh
environment). Everything runs offline (``--no-build-isolation``, ``--no-index``).
"""

from __future__ import annotations

import importlib.metadata
import importlib.util
import os
import re
import shutil
import subprocess
import sys
import sysconfig
import textwrap
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
URDFS = ("planar_3link.urdf", "ar10.urdf")
# Paths of a checkout that are not sources of the build (git-ignored outputs, environments).
IGNORE = shutil.ignore_patterns(
    ".git", ".venv*", "venv", "build", "dist", "*.egg-info", "__pycache__", ".*_cache", ".hypothesis", "runs"
)
ENV = {
    **{k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "PYTHONSTARTUP")},
    "OMP_NUM_THREADS": "1",
    "PYTHONNOUSERSITE": "1",
    "PIP_DISABLE_PIP_VERSION_CHECK": "1",
    "PIP_NO_INPUT": "1",
}


def _missing_tooling() -> str | None:
    """Why the wheel cannot be built and installed offline here, or None."""
    for module in ("pip", "setuptools", "ensurepip", "venv"):
        if importlib.util.find_spec(module) is None:
            return f"the build needs the module {module!r} in the running Python"
    major, minor = (int(x) for x in importlib.metadata.version("setuptools").split(".")[:2])
    if (major, minor) < (64, 0):
        return "pyproject.toml's build backend needs setuptools>=64"
    if (major, minor) < (70, 1) and importlib.util.find_spec("wheel") is None:
        return "setuptools<70.1 builds wheels only with the 'wheel' package installed"
    return None


_WHY_NOT = _missing_tooling()
needs_tooling = pytest.mark.skipif(_WHY_NOT is not None, reason=str(_WHY_NOT))


def run(*cmd, cwd, env=ENV, timeout=180) -> subprocess.CompletedProcess:
    p = subprocess.run(
        [str(c) for c in cmd], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout
    )
    assert p.returncode == 0, f"{cmd} exited {p.returncode}\nstdout:\n{p.stdout}\nstderr:\n{p.stderr}"
    return p


def readme_block(section: str, lang: str) -> str:
    """The first ```lang code block of the README's ``## section``."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    body = re.search(rf"^## {re.escape(section)}\n(.*?)(?=^## |\Z)", text, re.M | re.S)
    assert body, f"README.md has no '## {section}' section"
    block = re.search(rf"^```{lang}\n(.*?)^```", body.group(1), re.M | re.S)
    assert block, f"README.md's '{section}' has no {lang} block"
    return block.group(1)


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """``pip wheel --no-deps .`` of a copy of the checkout (a stale ``build/`` in the checkout
    would otherwise leak into the wheel, and the build writes nothing into the checkout)."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    shutil.copytree(ROOT, src, ignore=IGNORE)
    out = tmp / "dist"
    run(
        sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "--no-index",
        "-w", out, src, cwd=tmp,
    )  # fmt: skip
    (whl,) = out.glob("torch_constraints-*.whl")
    return whl


@pytest.fixture(scope="module")
def fresh_env(wheel, tmp_path_factory) -> Path:
    """A new virtual environment with the wheel installed by its own pip; then a ``.pth`` file
    giving it the running environment's dependencies. Returns its ``bin`` (``Scripts``) folder."""
    env = tmp_path_factory.mktemp("venv") / "env"
    run(sys.executable, "-m", "venv", env, cwd=env.parent)
    scripts = "Scripts" if os.name == "nt" else "bin"
    python = env / scripts / ("python.exe" if os.name == "nt" else "python")
    run(python, "-m", "pip", "install", "-q", "--no-deps", "--no-index", wheel, cwd=env.parent)
    site = run(python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])", cwd=env.parent)
    # Where the running environment's packages are: its site-packages and each dependency's.
    outer = {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]}
    for req in importlib.metadata.requires("torch_constraints") or []:
        if "extra ==" not in req:
            name = re.match(r"[A-Za-z0-9._-]+", req).group(0)
            outer.add(os.fspath(importlib.metadata.distribution(name).locate_file("")))
    (Path(site.stdout.strip()) / "_outer_site.pth").write_text("".join(f"{d}\n" for d in sorted(outer)))
    return env / scripts


@needs_tooling
def test_wheel_contents(wheel):
    archive = zipfile.ZipFile(wheel)
    names = set(archive.namelist())
    for urdf in URDFS:
        assert f"torch_constraints/urdf/{urdf}" in names
    # pyproject.toml lists the packages explicitly: every module of the checkout is in the wheel.
    modules = {p.relative_to(ROOT).as_posix() for p in (ROOT / "torch_constraints").rglob("*.py")}
    assert modules, ROOT
    assert not modules - names, f"modules missing from the wheel: {sorted(modules - names)}"
    (entry_points,) = (n for n in names if n.endswith(".dist-info/entry_points.txt"))
    assert "torch-constraints = torch_constraints.cli:main" in archive.read(entry_points).decode()


@needs_tooling
def test_installed_wheel_runs_outside_the_checkout(fresh_env, tmp_path):
    work = tmp_path / "work"  # outside the checkout: nothing is found relative to it
    work.mkdir()
    assert ROOT not in work.parents
    demo = re.search(r'python -c "(.*?)"', readme_block("Command line", "bash"))
    assert demo, "README's command-line block no longer writes demo.csv with python -c"
    (work / "quick_start.py").write_text(readme_block("Quick start", "python"))
    (work / "demo_csv.py").write_text(demo.group(1))
    check = textwrap.dedent(
        """
        import runpy, sys
        from pathlib import Path

        import torch_constraints, torch_constraints.urdf
        from torch_constraints.systems import urdf_names, urdf_path
        from torch_constraints.systems import ar10, planar_arm

        prefix = Path(sys.prefix).resolve()
        assert Path(sys.prefix) != Path(sys.base_prefix), "not in the fresh venv"
        for f in (torch_constraints.__file__, torch_constraints.urdf.__file__,
                  planar_arm.DEFAULT_URDF, ar10.DEFAULT_URDF, urdf_path("ar10")):
            assert prefix in Path(f).resolve().parents, (f, "not from the fresh venv", prefix)
        assert not any("__editable__" in repr(f) for f in sys.meta_path), sys.meta_path
        assert urdf_names() == ["ar10", "planar_3link"], urdf_names()
        assert planar_arm.DEFAULT_URDF.is_file() and ar10.DEFAULT_URDF.is_file()
        assert urdf_path("planar_3link.urdf") == planar_arm.DEFAULT_URDF

        runpy.run_path("quick_start.py", run_name="__main__")
        assert torch_constraints.load("model.pt").rank == 1

        d = planar_arm.PlanarArm().generate("xz", n_traj=2, n_steps=5)
        assert tuple(d.X.shape) == (10, 3), d.X.shape
        h = ar10.AR10Hand().generate(n_traj=2, n_steps=5)
        assert tuple(h.X.shape) == (10, 4), h.X.shape

        runpy.run_path("demo_csv.py", run_name="__main__")
        print("ok")
        """
    )
    (work / "check.py").write_text(check)
    bindir = fresh_env
    python = next(p for p in (bindir / "python", bindir / "python.exe") if p.exists())
    assert run(python, "check.py", cwd=work).stdout.strip().endswith("ok")
    assert (work / "demo.csv").is_file()

    cli = bindir / ("torch-constraints.exe" if os.name == "nt" else "torch-constraints")
    opts = ["--ns-basis", "9", "--constraint-basis", "4"]
    fit = run(cli, "fit", "demo.csv", "--out", "model.pt", "-q", *opts, cwd=work)
    assert re.search(r"\brank 1\b", fit.stdout), fit.stdout
    assert (work / "model.pt").is_file() and (work / "model.pt.json").is_file()
    ev = run(cli, "evaluate", "model.pt", "demo.csv", cwd=work)
    assert re.search(r"\brank 1\b", ev.stdout), ev.stdout


@needs_tooling
def test_urdf_path_from_a_zip_import(fresh_env, wheel, tmp_path):
    """Imported from the wheel file itself (zipimport), the URDFs are extracted to real files."""
    bindir = fresh_env
    python = next(p for p in (bindir / "python", bindir / "python.exe") if p.exists())
    code = textwrap.dedent(
        """
        import sys, zipfile
        from torch_constraints.systems import urdf_path
        import torch_constraints
        assert torch_constraints.__file__.startswith(sys.argv[1]), torch_constraints.__file__
        p = urdf_path("ar10")
        assert p.is_file(), p
        assert p.read_bytes() == zipfile.ZipFile(sys.argv[1]).read("torch_constraints/urdf/ar10.urdf")
        print("ok")
        """
    )
    env = {**ENV, "PYTHONPATH": os.fspath(wheel)}
    assert run(python, "-c", code, wheel, cwd=tmp_path, env=env).stdout.strip() == "ok"


def test_urdf_path_in_this_install():
    """In the running (editable) install the helper gives the checkout's one copy of each file."""
    import torch_constraints
    from torch_constraints.systems import ar10, planar_arm, urdf_names, urdf_path

    assert urdf_names() == ["ar10", "planar_3link"]
    for name, default in (("planar_3link", planar_arm.DEFAULT_URDF), ("ar10", ar10.DEFAULT_URDF)):
        path = urdf_path(name)
        assert path == urdf_path(f"{name}.urdf") == default and path.is_file()
        assert path.read_bytes() == (ROOT / "urdf" / f"{name}.urdf").read_bytes()
        if Path(torch_constraints.__file__).resolve().parent == ROOT / "torch_constraints":
            assert path.resolve() == ROOT / "urdf" / f"{name}.urdf"  # not a copy
    with pytest.raises(FileNotFoundError, match="no URDF 'nope.urdf'.*planar_3link"):
        urdf_path("nope")
