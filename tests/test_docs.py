"""The documentation site: ``mkdocs build --strict`` (warnings, broken links and anchors are
errors) into a temporary folder, the notebooks rendered as tutorials from their committed outputs,
the API reference generated from the docstrings; the README stays short, and every relative link
of the Markdown pages points to a file of the checkout (as GitHub resolves it).
"""

from __future__ import annotations

import html
import importlib.util
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("[0-9][0-9]_*.ipynb"))
PAGES = [
    ROOT / "README.md",
    ROOT / "ARCHITECTURE.md",
    ROOT / "DESIGN_NOTES.md",
    *sorted((ROOT / "docs").rglob("*.md")),
]
# what mkdocs.yml needs: mkdocs, its theme and its plugins (pip install -e ".[docs]")
MODULES = ("mkdocs", "material", "mkdocstrings", "mkdocstrings_handlers.python", "mkdocs_jupyter", "pymdownx")
_MISSING = [m for m in MODULES if importlib.util.find_spec(m.split(".")[0]) is None]
needs_mkdocs = pytest.mark.skipif(
    bool(_MISSING), reason=f"the docs build needs {', '.join(_MISSING)}: pip install -e '.[docs]'"
)
LINK = re.compile(r"\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
FENCE = re.compile(r"^(```|~~~).*?^\1", re.M | re.S)


def text_of(page: Path) -> str:
    """The visible text of an HTML page, whitespace collapsed."""
    raw = page.read_text(encoding="utf-8")
    raw = re.sub(r"<(script|style)\b.*?</\1>", " ", raw, flags=re.S)
    return " ".join(html.unescape(re.sub(r"<[^>]+>", " ", raw)).split())


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("site")
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    cmd = [sys.executable, "-m", "mkdocs", "build", "--strict", "-f", ROOT / "mkdocs.yml", "-d", out]
    # run outside the checkout: the build writes nothing into it
    p = subprocess.run(cmd, cwd=out, env=env, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, f"mkdocs build --strict failed:\n{p.stdout}\n{p.stderr}"
    return out


@needs_mkdocs
def test_site_builds_strict(site):
    pages = ("usage", "results", "how_it_works", "troubleshooting", "design_notes", "architecture")
    for page in pages:
        assert (site / page / "index.html").is_file(), page
    home = text_of(site / "index.html")
    assert "Two commands" in home and "Quick start" in home  # the README is the home page
    # figures of the results pages are published with them
    assert (site / "experiments" / "results" / "fig4.png").is_file()


@needs_mkdocs
def test_notebooks_rendered_as_tutorials(site):
    assert NOTEBOOKS, "no notebooks"
    nav = (ROOT / "mkdocs.yml").read_text(encoding="utf-8")
    for nb_path in NOTEBOOKS:
        assert f"notebooks/{nb_path.name}" in nav, f"{nb_path.name} is not in mkdocs.yml's nav"
        page = site / "notebooks" / nb_path.stem / "index.html"
        assert page.is_file(), page
        text = text_of(page)
        nb = json.loads(nb_path.read_text(encoding="utf-8"))
        md = next(c for c in nb["cells"] if c["cell_type"] == "markdown")
        title = "".join(md["source"]).splitlines()[0].lstrip("# ").strip()
        assert title in text, (nb_path.name, title)
        code = next(c for c in nb["cells"] if c["cell_type"] == "code" and "".join(c["source"]).strip())
        first_line = "".join(code["source"]).strip().splitlines()[0]
        assert " ".join(first_line.split()) in text, (nb_path.name, first_line)
        # the committed outputs are shown (not executed at build time)
        assert "jp-OutputArea" in page.read_text(encoding="utf-8"), nb_path.name


@needs_mkdocs
def test_api_reference(site):
    raw = (site / "api" / "index.html").read_text(encoding="utf-8")
    for name in ("learn_constraints", "JacobianRows", "LearnedConstraints", "load", "evaluate"):
        assert f'id="torch_constraints.{name}"' in raw, name
    text = text_of(site / "api" / "index.html")
    assert "learn_constraints" in text and "JacobianRows" in text
    for page, name in (("training", "Trainer"), ("io", "read_recording"), ("metrics", "nppe")):
        assert name in text_of(site / "api" / page / "index.html"), (page, name)


def test_readme_is_short():
    size = (ROOT / "README.md").stat().st_size
    assert size <= 12 * 1024, f"README.md is {size} bytes (at most 12 KiB: the rest belongs in docs/)"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_relative_links_point_to_files(page):
    text = FENCE.sub("", page.read_text(encoding="utf-8"))
    broken = []
    for target in LINK.findall(text):
        path = target.split("#", 1)[0]
        if not path or re.match(r"[a-z][a-z0-9+.-]*:", path) or path.startswith("/"):
            continue  # an anchor on the page, a URL
        if not (page.parent / path).is_file():
            broken.append(target)
    assert not broken, f"{page.relative_to(ROOT)}: links to missing files: {broken}"
