"""Progress bars: tqdm, turned off where the output is not a terminal.

``disable=None`` is tqdm's "off unless the stream is a terminal": logs and pipes get no
carriage returns (``fit … 2>&1 | cat``). Notebook bars (``tqdm.auto`` in Jupyter) stay on.
"""

from __future__ import annotations

__all__ = ["bar"]


def bar(iterable=None, *, total: int | None = None, desc: str | None = None):
    """A tqdm bar over ``iterable`` (or of ``total`` steps) that vanishes when done."""
    from tqdm.auto import tqdm

    return tqdm(iterable, total=total, desc=desc, leave=False, disable=None)
