"""Filesystem paths of the URDFs shipped with the package (data package ``torch_constraints.urdf``).

The files live in the repository's top-level ``urdf/`` folder, which ``pyproject.toml`` ships as
the package ``torch_constraints.urdf``; they are read through :mod:`importlib.resources`, so they
are found in a wheel install and in an editable install alike, never relative to a checkout.
"""

from __future__ import annotations

import atexit
import contextlib
import importlib.resources
from functools import cache
from pathlib import Path

__all__ = ["URDF_PACKAGE", "urdf_names", "urdf_path"]

#: The package whose data files are the shipped URDFs.
URDF_PACKAGE = "torch_constraints.urdf"
#: What a missing shipped URDF means, for error messages.
MISSING_HINT = f"shipped as package data of {URDF_PACKAGE}: reinstall torch_constraints"

# Keeps files that importlib.resources had to extract (package imported from a zip) until exit.
_extracted = contextlib.ExitStack()
atexit.register(_extracted.close)


def _root():
    try:
        return importlib.resources.files(URDF_PACKAGE)
    except ModuleNotFoundError as e:
        raise FileNotFoundError(
            f"the package data {URDF_PACKAGE} is not installed: reinstall torch_constraints "
            "(`pip install -e .` in a checkout, or the wheel); an editable install made before the "
            "URDFs became package data needs reinstalling too"
        ) from e


def urdf_names() -> list[str]:
    """Names of the shipped URDFs (without ``.urdf``), e.g. ``["ar10", "planar_3link"]``."""
    return sorted(f.name[: -len(".urdf")] for f in _root().iterdir() if f.name.endswith(".urdf"))


@cache
def urdf_path(name: str) -> Path:
    """Filesystem path of the shipped URDF ``name`` (``"planar_3link"`` or ``"planar_3link.urdf"``).

    In an installed (unpacked) wheel and in an editable install this is the file itself; for a
    package imported from a zip archive it is a temporary copy, kept until the interpreter exits.

    Raises:
        FileNotFoundError: no such URDF is shipped, or the package data is not installed.
    """
    filename = name if name.endswith(".urdf") else f"{name}.urdf"
    resource = _root().joinpath(filename)
    if not resource.is_file():
        raise FileNotFoundError(f"no URDF {filename!r} in {URDF_PACKAGE}; shipped: {urdf_names()}")
    return Path(_extracted.enter_context(importlib.resources.as_file(resource)))


def default_urdf(name: str) -> Path:
    """:func:`urdf_path` for a module constant: never raises, so that importing a module does not
    fail on a broken install; where the file is missing, the path where a wheel install puts it
    (which then does not exist, and the system's constructor reports it)."""
    try:
        return urdf_path(name)
    except FileNotFoundError:
        return Path(__file__).resolve().parent.parent / "urdf" / f"{name}.urdf"
