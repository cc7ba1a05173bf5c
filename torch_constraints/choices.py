"""The allowed values of the library's string options, defined once, and their check.

Each option is checked where it enters the library (:class:`~torch_constraints.Trainer`,
:func:`~torch_constraints.learn_constraints`, the public constructors), not again inside.
"""

from __future__ import annotations

from typing import Any

__all__ = [
    "CENTRES",
    "OBJECTIVES",
    "REFINES",
    "METHODS",
    "ROW_MODELS",
    "POLICY_MODELS",
    "check_choice",
]

#: RBF centre placement (:meth:`~torch_constraints.RBFBasis.fit`).
CENTRES = ("auto", "grid", "cells", "kmeans")
#: objectives that fit a constraint row: eq. (8) (Alg. 2), eq. (12) (Alg. 1, the same residual
#: through the candidate rows), eq. (10) (both terms).
OBJECTIVES = ("eq10", "eq8", "eq12")
#: row models: ``"auto"`` or a label of :class:`~torch_constraints.learn.rows.RowModel`
#: (``"mixed"`` is only chosen by ``"auto"``).
ROW_MODELS = ("auto", "constant", "rbf")
#: the joint refit of constant constraints after the rank is chosen.
REFINES = ("none", "eq10")
#: ``method``: the paper's steps as written, or with the closed form of constant constraints.
METHODS = ("paper", "joint")
#: models of the learnt null-space policy (:mod:`torch_constraints.policy`).
POLICY_MODELS = ("rbf", "mlp")


def check_choice(name: str, value: Any, choices: tuple) -> None:
    """``ValueError`` naming ``name`` unless ``value`` is one of ``choices``."""
    if not isinstance(value, str) or value not in choices:
        raise ValueError(f"{name} must be one of {choices}, got {value!r}")
