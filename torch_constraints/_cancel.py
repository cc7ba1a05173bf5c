"""Stopping the worker threads of a split batch (:func:`~torch_constraints.learn.parallel.run_split`).

Python delivers Ctrl-C (``KeyboardInterrupt``) to the main thread only; threads cannot be
killed. A worker runs under :func:`cancellable` with an event the main thread sets on an
interrupt, and the solvers' iteration loops call :func:`checkpoint`, which raises
:class:`Cancelled` in a worker whose event is set. Outside a worker it costs one attribute
lookup and never raises.
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Iterator

__all__ = ["Cancelled", "cancellable", "checkpoint"]

_local = threading.local()


class Cancelled(BaseException):
    """Raised in a worker thread whose batch was interrupted (a ``BaseException``, like
    ``KeyboardInterrupt``: code that catches ``Exception`` to try another fit lets it through)."""


def checkpoint() -> None:
    """Raise :class:`Cancelled` if this thread's work was cancelled."""
    event = getattr(_local, "event", None)
    if event is not None and event.is_set():
        raise Cancelled


@contextlib.contextmanager
def cancellable(event: threading.Event) -> Iterator[None]:
    """Run the block in this thread so that setting ``event`` stops it at a checkpoint."""
    _local.event = event
    try:
        yield
    finally:
        _local.event = None
