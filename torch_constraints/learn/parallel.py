"""A batch of independent problems split over threads, and the parts' results joined.

A solve is thousands of small ops; torch's intra-op threads split each op and wait on one
another, while parts of the batch run whole solves side by side. The problems are independent
and every random draw is the same for each problem, so each part computes what the whole batch
computes for its problems: to the bit while every solve fits in one chunk of points
(:func:`~torch_constraints.solvers.one_chunk`) and parts hold two or more problems; to rounding
otherwise (other chunks, or torch's single-matrix kernels for a part of one), which Algorithm 2's
state-dependent rows can amplify (design notes, "Threads: splitting a batch").
"""

from __future__ import annotations

import contextlib
import math
import signal
import threading
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass

import torch
from torch import Tensor

from .._cancel import cancellable
from ..models import ConstraintModel, NullSpaceComponent, pad_rows
from .record import TrainInfo

__all__ = ["SPLIT_MIN_PROBLEMS", "Fit", "n_workers", "run_split", "join_fits"]

#: ``workers="auto"`` splits a batch over threads from this many problems per thread (smaller
#: batches are many tiny ops, and two Python threads then wait on each other for the GIL;
#: design notes, "Threads: splitting a batch")
SPLIT_MIN_PROBLEMS = 16


@dataclass
class Fit:
    """One fit's result: the step-1 model (``None`` when ``u_ns`` was given), the constraint
    model, ``u_ns`` at the training points ``(B, N, Q)`` and what training did."""

    ns: NullSpaceComponent | None
    constraint: ConstraintModel
    U_ns: Tensor
    info: TrainInfo


def n_workers(workers: int | str, X: Tensor) -> int:
    """Threads that share the batch ``X (B, N, P)``: ``workers``, or for ``"auto"`` torch's CPU
    threads when the batch has at least :data:`SPLIT_MIN_PROBLEMS` problems per thread."""
    if workers == "auto":
        n = torch.get_num_threads() if X.device.type == "cpu" else 1
        n = n if X.shape[0] >= SPLIT_MIN_PROBLEMS * n else 1
    else:
        n = int(workers)
    return max(1, min(n, X.shape[0]))


def run_split(part: Callable[[int, Tensor], Fit], B: int, n: int, device) -> Fit:
    """``part(i, idx)`` on ``n`` consecutive parts ``idx`` of the ``B`` problems, in ``n``
    threads with ``torch.get_num_threads() // n`` torch threads each (restored after), joined
    by :func:`join_fits`. An error in a part is re-raised here; an interrupt here (Ctrl-C) stops
    the workers at their solvers' next iteration and is re-raised once they have ended."""
    parts = torch.arange(B, device=device).tensor_split(n)
    out: list = [None] * n
    errors: list = [None] * n

    stop = threading.Event()
    ended = [threading.Event() for _ in range(n)]

    def work(i: int, idx: Tensor) -> None:
        try:
            with cancellable(stop):
                out[i] = part(i, idx)
        except BaseException as e:  # re-raised in the caller's thread
            errors[i] = e
        finally:
            ended[i].set()

    def wait_all() -> None:
        # events first, not Thread.join: a join interrupted by Ctrl-C can leave the thread
        # reported as ended while it runs on (CPython 3.11)
        for ev in ended:
            while not ev.wait(0.25):  # wakes up to take a pending Ctrl-C
                pass
        for th in pool[:started]:
            th.join()  # ending: returns at once

    threads = torch.get_num_threads()
    torch.set_num_threads(max(1, threads // n))
    pool = [threading.Thread(target=work, args=(i, idx), daemon=True) for i, idx in enumerate(parts)]
    started = 0
    try:
        with _no_sigint():  # the workers inherit the mask: Ctrl-C goes to this thread
            for th in pool:
                th.start()
                started += 1
        wait_all()
    except BaseException:  # Ctrl-C reaches this thread only: stop the workers, then re-raise
        stop.set()
        for ev in ended[started:]:
            ev.set()  # never started
        wait_all()
        raise
    finally:
        torch.set_num_threads(threads)
    for e in errors:
        if e is not None:
            raise e
    return join_fits(out)


@contextlib.contextmanager
def _no_sigint() -> Iterator[None]:
    """SIGINT blocked in this thread for the block (POSIX; elsewhere nothing): threads started
    here block it too, so the kernel hands Ctrl-C to the main thread, which stops them."""
    mask = getattr(signal, "pthread_sigmask", None)
    if mask is None or threading.current_thread() is not threading.main_thread():
        yield
        return
    old = mask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        mask(signal.SIG_SETMASK, old)


def merge_logs(logs: Sequence[list], sizes: Sequence[int]) -> list:
    """The ``(tag, history (T, B_i, C))`` logs of the parts of a batch as one log over all
    problems: the k-th entry of a tag in each part is joined (``nan`` where a part has none,
    or past its iterations and restarts)."""
    keys: list = []
    tables = []
    for log in logs:
        seen: dict = {}
        table = {}
        for tag, hist in log:
            key = (tag, seen.get(tag, 0))
            seen[tag] = key[1] + 1
            table[key] = hist
            if key not in keys:
                keys.append(key)
        tables.append(table)
    out = []
    for key in keys:
        hs = [t.get(key) for t in tables]
        like = next(h for h in hs if h is not None)
        T, C = max(h.shape[0] for h in hs if h is not None), max(h.shape[2] for h in hs if h is not None)
        full = [like.new_full((T, b, C), math.nan) for b in sizes]
        for f, h in zip(full, hs, strict=True):
            if h is not None:
                f[: h.shape[0], :, : h.shape[2]] = h
        out.append((key[0], torch.cat(full, 1)))
    return out


def join_fits(fits: Sequence[Fit]) -> Fit:
    """The fits of consecutive parts of a batch as one fit."""
    ns = None if fits[0].ns is None else NullSpaceComponent.cat([f.ns for f in fits])
    cm = ConstraintModel.cat([f.constraint for f in fits])
    S = len(cm.weights)
    infos = [f.info for f in fits]
    i0 = infos[0]
    sizes = [f.constraint.active.shape[0] for f in fits]
    cat = lambda name: _cat_field([getattr(i, name) for i in infos], sizes)  # noqa: E731
    fields = {name: cat(name) for name in TrainInfo.PER_PROBLEM if name != "row_kind"}
    info = TrainInfo(
        ns_basis=i0.ns_basis,
        constraint_basis=i0.constraint_basis,
        row_kind=torch.cat([pad_rows(i.row_kind, S) for i in infos]),
        log=merge_logs([i.log for i in infos], sizes),
        method=i0.method,
        **fields,
    )
    return Fit(ns, cm, torch.cat([f.U_ns for f in fits]), info)


def _cat_field(parts: Sequence[Tensor | None], sizes: Sequence[int]) -> Tensor | None:
    """A per-problem field of the parts joined; parts without it get ``False``, ``0`` or
    ``nan`` (``None`` where no part has it)."""
    like = next((p for p in parts if p is not None), None)
    if like is None:
        return None
    fill = False if like.dtype == torch.bool else (0 if not like.is_floating_point() else math.nan)
    return torch.cat(
        [
            p if p is not None else like.new_full((b, *like.shape[1:]), fill)
            for p, b in zip(parts, sizes, strict=True)
        ]
    )
