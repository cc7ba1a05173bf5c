"""Batched least-squares solvers behind one protocol.

A :class:`Solver` is a callable ``solver(problem, W0, max_iter=..., progress=None) -> (W,
SolveInfo)`` on a :class:`BasisLeastSquares` problem of ``B`` independent problems (see
:mod:`.problem`). Two are built in, named in :data:`SOLVERS`:

* ``"lm"`` — :class:`LevenbergMarquardt`, the paper's optimiser, batched: every problem keeps
  its own damping, step acceptance and convergence test (Nielsen's damping update with
  Marquardt's diagonal scaling, as in MINPACK); the default (design notes, "Default solver:
  Levenberg–Marquardt").
* ``"lbfgs"`` — :class:`LBFGS`, ``torch.optim.LBFGS`` with a strong-Wolfe line search, run per
  problem (one shared line search over a sum of problems would couple them), with the
  objective rescaled between rounds so that torch's absolute curvature threshold
  (``y^T s > 1e-10``) does not stall it near convergence.

A new solver is one class with that call signature, added to :data:`SOLVERS` (or passed as
``solver=`` directly).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from torch import Tensor

from .lbfgs import LBFGS, lbfgs
from .lm import LevenbergMarquardt, levenberg_marquardt
from .problem import BasisLeastSquares, PointResidual, SolveInfo, one_chunk

__all__ = [
    "BasisLeastSquares",
    "LBFGS",
    "LevenbergMarquardt",
    "PointResidual",
    "SOLVERS",
    "SolveInfo",
    "Solver",
    "lbfgs",
    "levenberg_marquardt",
    "make_solver",
    "one_chunk",
    "solve",
]


@runtime_checkable
class Solver(Protocol):
    """Minimises a :class:`BasisLeastSquares` problem from ``W0 (B, M, K)``; ``progress``: the
    description of an iteration bar (``None``: none; a solver may ignore it)."""

    def __call__(
        self, problem: BasisLeastSquares, W0: Tensor, max_iter: int = 100, progress: str | None = None
    ) -> tuple[Tensor, SolveInfo]: ...


#: the solvers known by name (``solver="lm"`` etc.)
SOLVERS: dict[str, type] = {"lm": LevenbergMarquardt, "lbfgs": LBFGS}


def make_solver(solver: str | Solver) -> Solver:
    """The solver named ``solver`` (a key of :data:`SOLVERS`) with its default settings, or
    ``solver`` itself if it is a :class:`Solver` already."""
    if isinstance(solver, str):
        if solver not in SOLVERS:
            raise ValueError(f"solver must be one of {tuple(SOLVERS)}, got {solver!r}")
        return SOLVERS[solver]()
    if not isinstance(solver, Solver):
        raise ValueError(f"solver must be one of {tuple(SOLVERS)} or a Solver, got {solver!r}")
    return solver


def solve(
    problem: BasisLeastSquares, W0: Tensor, solver: str | Solver = "lm", **kw
) -> tuple[Tensor, SolveInfo]:
    """``make_solver(solver)(problem, W0, **kw)``."""
    return make_solver(solver)(problem, W0, **kw)
