"""MkDocs hook: the site is built from the repository's own files, one copy of each text.

* ``README.md`` is the home page (``index.md``); ``ARCHITECTURE.md`` and ``DESIGN_NOTES.md`` (which
  stay at the repository root) are the pages ``architecture.md`` and ``design_notes.md``; the
  tutorial notebooks ``notebooks/NN_*.ipynb`` are pages at their own paths (rendered by
  mkdocs-jupyter from their committed outputs, not executed). Nothing is copied into ``docs/``.
* Every file of the repository that a page links to with a relative link (results files, their
  figures, scripts) is published at its repository path, so the links that work on GitHub work on
  the site too; the links are rewritten to the site's paths (``../experiments/results/x.md`` from
  ``docs/results.md`` becomes ``experiments/results/x.md``). A link to a file that does not exist
  is left alone, and ``mkdocs build --strict`` fails on it.
"""

from __future__ import annotations

import posixpath
import re
from pathlib import Path

from mkdocs.plugins import event_priority
from mkdocs.structure.files import File, Files

# repository path -> page of the site (the rest of docs/ keeps its own path)
INCLUDED = {
    "README.md": "index.md",
    "ARCHITECTURE.md": "architecture.md",
    "DESIGN_NOTES.md": "design_notes.md",
}
NOTEBOOKS = "notebooks/[0-9][0-9]_*.ipynb"
# a Markdown link or image target: ](target) or ](target "title")
LINK = re.compile(r"(\]\()([^)\s]+)((?:\s+\"[^\"]*\")?\))")
FENCE = re.compile(r"^(```|~~~).*?^\1", re.M | re.S)

_site_of: dict[str, str] = {}  # repository path -> site path (src_uri)
_repo_of: dict[str, str] = {}  # site path -> repository path


def _root(config) -> Path:
    return Path(config.config_file_path).resolve().parent


def _targets(text: str) -> list[str]:
    """Relative link targets of a Markdown text (outside fenced code), anchors stripped."""
    out = []
    for m in LINK.finditer(FENCE.sub("", text)):
        target = m.group(2).split("#", 1)[0]
        if target and not re.match(r"[a-z][a-z0-9+.-]*:|/", target):
            out.append(target)
    return out


def _add(files: Files, config, repo_path: str, site_path: str, root: Path) -> None:
    if site_path in _repo_of or files.get_file_from_path(site_path) is not None:
        return
    _site_of[repo_path], _repo_of[site_path] = site_path, repo_path
    if site_path == repo_path:  # a real file of the tree rooted at the repository (what
        # mkdocs-jupyter's wrapper of a notebook needs: it reads src_dir, not a generated path)
        f = File(repo_path, str(root), config.site_dir, config.use_directory_urls)
    else:
        f = File.generated(config, site_path, abs_src_path=str(root / repo_path))
    files.append(f)


@event_priority(100)  # before mkdocs-jupyter wraps the notebooks
def on_files(files: Files, *, config) -> Files:
    root = _root(config)
    docs = Path(config.docs_dir).resolve().relative_to(root).as_posix()
    _site_of.clear()
    _repo_of.clear()
    for f in files:
        _site_of[f"{docs}/{f.src_uri}"], _repo_of[f.src_uri] = f.src_uri, f"{docs}/{f.src_uri}"
    for repo_path, site_path in INCLUDED.items():
        _add(files, config, repo_path, site_path, root)
    for nb in sorted(root.glob(NOTEBOOKS)):
        _add(files, config, nb.relative_to(root).as_posix(), nb.relative_to(root).as_posix(), root)
    # publish what the pages link to, and what those files link to in turn
    queue = [p for p in _site_of if p.endswith(".md")]
    while queue:
        repo_path = queue.pop()
        for target in _targets((root / repo_path).read_text(encoding="utf-8")):
            linked = posixpath.normpath(posixpath.join(posixpath.dirname(repo_path), target))
            if linked in _site_of or linked.startswith("../") or not (root / linked).is_file():
                continue
            _add(files, config, linked, linked, root)
            if linked.endswith(".md"):
                queue.append(linked)
    return files


def on_page_markdown(markdown: str, *, page, config, files) -> str:
    """Links written relative to the file's place in the repository -> relative to the page."""
    repo_path = _repo_of.get(page.file.src_uri)
    if repo_path is None:
        return markdown
    here = posixpath.dirname(page.file.src_uri) or "."

    def fix(m: re.Match) -> str:
        target, _, anchor = m.group(2).partition("#")
        if not target or re.match(r"[a-z][a-z0-9+.-]*:|/", target):
            return m.group(0)
        linked = posixpath.normpath(posixpath.join(posixpath.dirname(repo_path), target))
        site = _site_of.get(linked)
        if site is None:
            return m.group(0)  # left for mkdocs to report
        new = posixpath.relpath(site, here) + (f"#{anchor}" if anchor else "")
        return m.group(1) + new + m.group(3)

    parts = re.split(r"(^(?:```|~~~).*?^(?:```|~~~)[^\n]*$)", markdown, flags=re.M | re.S)
    return "".join(p if i % 2 else LINK.sub(fix, p) for i, p in enumerate(parts))


# Sphinx roles in the docstrings (":func:`~torch_constraints.load`"), as Markdown renders them
ROLE = re.compile(r":(?:py:)?(?:func|class|meth|attr|mod|data|exc|obj):<code>(~?)([\w.\s]+)</code>")


def on_page_content(html: str, *, page, config, files) -> str:
    """A Sphinx role becomes a cross-reference (resolved by mkdocs-autorefs where the object is
    documented on the site, else plain code)."""

    def ref(m: re.Match) -> str:
        path = re.sub(r"\s+", "", m.group(2))  # a role may wrap in the docstring
        title = path.rsplit(".", 1)[-1] if m.group(1) else path
        return f'<autoref optional identifier="{path}"><code>{title}</code></autoref>'

    return ROLE.sub(ref, html)
