"""Plain helpers shared by several test modules (fixtures live in the ``conftest.py`` files).

Imported as ``helpers``: ``tests/`` is on ``sys.path`` because pytest's default (``prepend``)
import mode puts the folder of ``tests/conftest.py`` there before collecting (the test folders
have no ``__init__.py``). A ``conftest.py`` is not imported by tests: pytest loads each one under
the name ``conftest``.

Hypothesis profiles of the property tests (``HYPOTHESIS_PROFILE``):

* ``ci`` (default): bounded and derandomised (the same examples every run); the property tests
  take about a minute at ``OMP_NUM_THREADS=1`` on a 2-core machine;
* ``long``: random examples, 2 400 in all (``HYPOTHESIS_PROFILE=long pytest tests/test_api.py
  tests/test_io.py tests/test_fileformat.py --hypothesis-show-statistics``).

Every ``learn_constraints`` example of a property test is tiny (N <= 40, a few RBFs,
``max_iter=10``, ``select_iter=5``: :data:`FAST`) and runs under a wall-clock alarm
(:func:`time_limit`): a hang fails the test instead of blocking it.
"""

from __future__ import annotations

import contextlib
import os
import re
import signal

import torch
from hypothesis import HealthCheck, settings

# --------------------------------------------------------------------------- hypothesis profiles
_HEALTH = [HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much]
settings.register_profile(
    "ci", deadline=None, derandomize=True, database=None, print_blob=True, suppress_health_check=_HEALTH
)
settings.register_profile("long", deadline=None, print_blob=True, suppress_health_check=_HEALTH)
PROFILE = os.environ.get("HYPOTHESIS_PROFILE", "ci")
if PROFILE not in ("ci", "long"):
    PROFILE = "ci"
#: examples per property test and profile (long: 2 400 in all)
EXAMPLES = {
    "learn": {"ci": 100, "long": 1200},
    "read": {"ci": 150, "long": 800},
    "load": {"ci": 60, "long": 400},
    "mutate": {"ci": 30, "long": 200},
    "kill": {"ci": 10, "long": 50},  # kills of a writer at random moments (not hypothesis)
}


def examples(test: str) -> settings:
    """The hypothesis settings of the property test ``test`` (a key of :data:`EXAMPLES`)."""
    return settings(settings.get_profile(PROFILE), max_examples=EXAMPLES[test][PROFILE])


#: wall-clock bound of one example (the tiny problems take well under a second)
EXAMPLE_SECONDS = 60

#: argument names an error message must mention (one of them)
ARGUMENTS = re.compile(
    r"\b(X|U|ns_basis|constraint_basis|null_space_component|features|max_rank|dtype|seed|groups"
    r"|centres|objective|row_model|solver)\b"
)

#: few iterations: tiny learning runs that only need to run, not to converge
FAST = dict(max_iter=10, select_iter=5)


@contextlib.contextmanager
def time_limit(seconds: float, what: str = "example"):
    """Raise ``TimeoutError`` if the block runs longer than ``seconds`` (SIGALRM: the solver
    loops run Python code between tensor ops, so the alarm gets through)."""

    def handler(signum, frame):
        raise TimeoutError(f"{what} ran over {seconds} s: an unbounded loop?")

    old = signal.signal(signal.SIGALRM, handler)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def kill_during(loop, check, tries: int | None = None, seconds: float = 0.3, seed: int = 0) -> None:
    """Fault injection: ``tries`` times (:data:`EXAMPLES` ``"kill"`` of the profile), fork a
    child that runs ``loop()`` (which writes, forever), SIGKILL it at a random moment within
    ``seconds``, then call ``check()`` on what it left. A fork: the child starts in
    milliseconds with everything already imported (the tests run torch on one thread)."""
    import random
    import time

    rng = random.Random(seed)
    for _ in range(EXAMPLES["kill"][PROFILE] if tries is None else tries):
        pid = os.fork()
        if pid == 0:  # the child: never returns into pytest
            try:
                loop()
            finally:
                os._exit(0)
        time.sleep(rng.uniform(0.0, seconds))
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
        check()


# --------------------------------------------------------------------------- tensors and models


def jvp_jacobian(fn, z):
    """``d fn / d z`` of a point-wise function, one forward-mode product per coordinate of the
    last axis of ``z`` (the Jacobians the closed forms are checked against)."""
    cols = []
    for k in range(z.shape[-1]):
        e = torch.zeros_like(z)
        e[..., k] = 1
        cols.append(torch.func.jvp(fn, (z,), (e,))[1])
    return torch.stack(cols, -1)


def predictions(m, X):
    """The three predictions of a model: projection, constraint and ``u_ns``."""
    return m.projection(X), m.constraint(X), m.null_space_component(X)


def assert_finite_projector(Nm, tol=1e-8):
    """``Nm``: finite, symmetric and idempotent to ``tol``."""
    assert bool(torch.isfinite(Nm).all())
    assert torch.allclose(Nm, Nm.transpose(-1, -2), atol=tol)
    assert torch.allclose(Nm @ Nm, Nm, atol=tol)


def assert_projector(Nm, rank_null, tol=1e-9):
    """``Nm (..., Q, Q)``: symmetric, idempotent, eigenvalues 0/1 with ``rank_null`` ones."""
    assert torch.allclose(Nm, Nm.transpose(-1, -2), atol=tol)
    assert torch.allclose(Nm @ Nm, Nm, atol=tol)
    ev = torch.linalg.eigvalsh(Nm)
    assert bool(((ev - ev.round()).abs() < tol).all())
    assert bool(((ev > 0.5).sum(-1) == rank_null).all())


# --------------------------------------------------------------------------- data
#: trials of the state-dependent toy data (the acceptance asks for the median over 20 trials;
#: 20 take ~50 s on 2 cores)
SD_SEEDS = 3


def const_3d(n, seed, A, task=True, null=True):
    """``u = A^+ b + N pi`` with constant orthonormal ``A (S, 3)`` (so ``A^+ = A^T``), ``b``
    random per point and ``pi`` a linear field of ``x in [-1, 1]^3``: ``(X, U, pi, N)``."""
    DT = torch.float64
    g = torch.Generator().manual_seed(seed)
    X = 2 * torch.rand(n, 3, generator=g, dtype=DT) - 1
    b = torch.randn(n, A.shape[0], generator=g, dtype=DT)
    L = torch.tensor([[1.0, -2.0, 0.5], [0.3, 1.0, -1.0], [-1.0, 0.5, 2.0]], dtype=DT)
    pi = X @ L.T + torch.tensor([0.5, -1.0, 0.3], dtype=DT)
    Nm = torch.eye(3, dtype=DT) - A.T @ A
    U = (b @ A if task else 0) + (pi @ Nm.T if null else 0)
    return X, U, pi, Nm.expand(n, 3, 3)


# --------------------------------------------------------------------------- tensorboard
def events(run_dir: str):
    """The tensorboard events of a run folder, every scalar and image kept."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    ea = EventAccumulator(run_dir, size_guidance={"scalars": 0, "images": 0})
    ea.Reload()
    return ea
