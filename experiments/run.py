"""The one entry point of the experiment scripts.

    python experiments/run.py NAME [--quick] [--results-dir DIR] [-- ARGS]
    python experiments/run.py all [--quick] [--results-dir DIR]
    python experiments/run.py --list

Runs ``experiments/NAME.py`` (or ``experiments/ablations/NAME.py``) in a subprocess with this
Python, as ``python experiments/NAME.py [quick arguments] ARGS [--results-dir DIR]``; ``all``
runs the paper's five artefacts (Table I, Fig. 4, Table II, Fig. 5, AR10) in that order.
Without ``--quick`` or ``--results-dir`` a script writes to ``experiments/results/``, replacing
the committed results. ``--quick`` runs an artefact's smoke arguments (few trials; fig5: few
RBFs — not the paper's numbers) and writes to ``runs/reproduce-quick/`` under the current
folder; ``--results-dir DIR`` writes to DIR instead (every script takes ``--results-dir``,
through ``_common.parse_args``). ARGS after ``--`` go to the script; they come after the quick
arguments, so a repeated option wins (``run.py fig4 --quick -- --trials 1``).

Nothing here imports a script, or the library: a script runs exactly as from the shell.
"""

from __future__ import annotations

import argparse
import ast
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ABLATIONS = HERE / "ablations"
COMMITTED = HERE / "results"
QUICK_DIR = Path("runs") / "reproduce-quick"
#: The paper's artefacts, in the order of ``all``.
ARTEFACTS = ("table1", "fig4", "table2", "fig5", "ar10")
#: Smoke arguments of ``--quick`` (seconds for fig4 to minutes for the others: parts of
#: table1, table2 and ar10 do not shrink with the trials).
QUICK = {
    "table1": ["--trials", "2"],
    "fig4": ["--trials", "2"],
    "table2": ["--trials", "1", "--batch", "1"],
    "fig5": ["--quick"],
    "ar10": ["--trials", "1", "--batch", "1", "--restarts", "1"],
}
PROG = "run.py"


def scripts() -> dict[str, Path]:
    """``name: path`` of every script: ``experiments/*.py`` and ``experiments/ablations/*.py``,
    without the shared module (``_*.py``) and this entry point."""
    found: dict[str, Path] = {}
    for folder in (HERE, ABLATIONS):
        for path in sorted(folder.glob("*.py")):
            if path.name.startswith("_") or path.resolve() == Path(__file__).resolve():
                continue
            if path.stem in found:
                raise SystemExit(f"{PROG}: error: two scripts named {path.stem}: {found[path.stem]}, {path}")
            found[path.stem] = path
    return found


def summary(path: Path, width: int = 100) -> str:
    """The first paragraph of a script's docstring (read, not imported), on one line, at most
    ``width`` characters."""
    doc = ast.get_docstring(ast.parse(path.read_text(encoding="utf-8"))) or ""
    text = " ".join(doc.strip().split("\n\n")[0].split())
    return text if len(text) <= width else text[: width - 1].rstrip() + "…"


def listing(known: dict[str, Path]) -> str:
    groups = {
        "artefacts of the paper ('all' runs them in this order)": [n for n in ARTEFACTS if n in known],
        "other scripts": [n for n, p in known.items() if n not in ARTEFACTS and p.parent == HERE],
        "ablations (experiments/ablations/, see its README.md)": [
            n for n, p in known.items() if p.parent == ABLATIONS
        ],
    }
    width = max(map(len, known), default=0)
    lines = []
    for title, names in groups.items():
        if not names:
            continue
        lines.append(f"{title}:")
        for n in names:
            quick = f"  [--quick: {' '.join(QUICK[n])}]" if n in QUICK else ""
            lines.append(f"  {n:{width}}  {summary(known[n])}{quick}")
    return "\n".join(lines)


def snapshot(folder: Path) -> dict[str, tuple[int, int]]:
    """``name: (size, mtime_ns)`` of the files in ``folder`` (empty if it does not exist)."""
    if not folder.is_dir():
        return {}
    return {p.name: (p.stat().st_size, p.stat().st_mtime_ns) for p in folder.iterdir() if p.is_file()}


def shown(path: Path) -> str:
    """The script as the results files name it: relative to the repository root."""
    try:
        return path.relative_to(HERE.parent).as_posix()
    except ValueError:
        return os.fspath(path)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog=PROG,
        description="Run an experiment script (experiments/NAME.py or experiments/ablations/NAME.py) "
        "in a subprocess; 'all': the paper's five artefacts.",
        epilog="--quick runs: " + "; ".join(f"{n} {' '.join(a)}" for n, a in QUICK.items()) + ". "
        "Script arguments go after '--', e.g. run.py table1 --quick -- --trials 5.",
    )
    ap.add_argument("name", nargs="?", metavar="NAME", help="a script (see --list), or 'all'")
    ap.add_argument("--list", action="store_true", help="list the scripts and exit")
    ap.add_argument(
        "--quick",
        action="store_true",
        help=f"the artefacts' smoke arguments, not the paper's numbers; written to {QUICK_DIR}/ "
        "(under the current folder) unless --results-dir is given",
    )
    ap.add_argument(
        "--results-dir",
        type=Path,
        metavar="DIR",
        help="where the scripts write (default: experiments/results, replacing the committed results)",
    )
    return ap


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    extra: list[str] = []
    if "--" in argv:  # split here: argparse's handling of '--' differs between Python versions
        i = argv.index("--")
        argv, extra = argv[:i], argv[i + 1 :]
    ap = build_parser()
    args = ap.parse_args(argv)
    known = scripts()
    if args.list:
        print(listing(known))
        return 0
    if args.name is None:
        ap.error("give a NAME (see --list) or 'all'")
    if args.name != "all" and args.name not in known:
        ap.error(f"no script {args.name!r}; one of: {', '.join(known)}, all (see --list)")
    names = list(ARTEFACTS) if args.name == "all" else [args.name]
    if extra and args.name == "all":
        ap.error("script arguments after '--' need one NAME, not 'all' (the scripts' options differ)")
    if any(a == "--results-dir" or a.startswith("--results-dir=") for a in extra):
        ap.error("give --results-dir to run.py (before '--'), not to the script")
    if args.quick and (no_quick := [n for n in names if n not in QUICK]):
        ap.error(
            f"{no_quick[0]} has no --quick smoke run (only {', '.join(QUICK)} have); "
            "pass its own options after '--'"
        )
    results = args.results_dir if args.results_dir is not None else (QUICK_DIR if args.quick else None)
    results = None if results is None else results.resolve()
    folder = COMMITTED if results is None else results
    redirect = folder != COMMITTED.resolve()
    before = snapshot(COMMITTED)
    for name in names:
        script = known[name]
        script_args = [*(QUICK[name] if args.quick else []), *extra]
        if results is not None:
            script_args += ["--results-dir", os.fspath(results)]
        print(f"== {name}: python {' '.join([shown(script), *script_args])}", flush=True)
        t0 = time.time()
        try:
            rc = subprocess.call([sys.executable, os.fspath(script), *script_args])
        except KeyboardInterrupt:
            print(f"{PROG}: interrupted", file=sys.stderr)
            return 130
        if rc != 0:
            print(f"{PROG}: {name} failed (exit status {rc})", file=sys.stderr)
            return rc if rc > 0 else 1
        new = sorted(n for n, (_, mtime) in snapshot(folder).items() if mtime >= (t0 - 1) * 1e9)
        print(f"== {name}: done in {time.time() - t0:.0f} s; wrote {', '.join(new) or 'nothing'} in {folder}")
    if redirect:
        changed = sorted(n for n, v in snapshot(COMMITTED).items() if before.get(n) != v)
        if changed:  # by a script that ignores --results-dir, or by another process
            print(
                f"{PROG}: warning: {', '.join(changed)} in {COMMITTED} changed during the run",
                file=sys.stderr,
            )
    print(f"results written to {folder}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
