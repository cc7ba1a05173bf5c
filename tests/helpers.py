"""Plain helpers shared by several test modules (fixtures live in the ``conftest.py`` files).

Imported as ``helpers``: ``tests/`` is on ``sys.path`` because pytest's default (``prepend``)
import mode puts the folder of ``tests/conftest.py`` there before collecting (the test folders
have no ``__init__.py``). A ``conftest.py`` is not imported by tests: pytest loads each one under
the name ``conftest``.
"""

from __future__ import annotations

import torch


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
