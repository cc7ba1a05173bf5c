"""Seed ensembles of learnt constraints: one data set, several fits, one projection.

Algorithm 2's state-dependent rows are fitted by non-convex solves (eq. 8 from restarts) with
a random validation split and k-means centres, and away from the training states the fit
that one seed gives can turn anywhere: on the planar arm (Fig. 5) the single models of
different seeds end the replay of an unseen target anywhere from on to far off the
true-constraint rollout, their ensembles closer to it (design notes, "Seed ensembles"). The
fits agree on the training states and part ways off them in different directions, so
averaging them (bagging over seeds) keeps what they share. The average is taken over eq. (3)'s
projections, the quantity the rows parametrise up to rotations within the row space (which
differ from fit to fit).
"""

from __future__ import annotations

import contextlib
import json
import os
import secrets
import time
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from ._files import atomic_write, dir_lock, remove_stale
from .api import learn_constraints
from .fileformat import load_checked
from .model import LearnedConstraints

__all__ = ["ConstraintEnsemble", "learn_ensemble", "load_ensemble"]

_MANIFEST = "ensemble.json"
_FORMAT = "torch_constraints.ensemble"


class ConstraintEnsemble:
    """``K`` single-problem models of one data set combined through their projections.

    Each member ``k`` gives ``N_k(x) = I - A_k^+ A_k`` (eq. 3). The ensemble's ``N(x)`` is the
    orthogonal projector of rank ``Q - S`` nearest (Frobenius norm) to their mean: the span of
    the ``Q - S`` leading eigenvectors of ``mean_k N_k(x)``, ``S`` the rank most members have
    (ties: the lower). Members of another rank are not averaged (``used``): a wrong rank is
    a different model, not noise around the right one.

    It has the predictions :mod:`torch_constraints.control` needs (``projection``,
    ``constraint``, ``null_space_component``), so ``control.projected_policy(ensemble, ...)``
    replays through it (form b).

    Args:
        members: single-problem :class:`~torch_constraints.LearnedConstraints`, learnt on the
            same states (same state dimension, dtype and device).
    """

    batched = False

    def __init__(self, members: Iterable[LearnedConstraints]):
        members = tuple(members)
        if not members:
            raise ValueError("ConstraintEnsemble needs at least one member")
        for i, m in enumerate(members):
            if not isinstance(m, LearnedConstraints):
                raise TypeError(f"member {i} is a {type(m).__name__}, not a LearnedConstraints")
            if m.batched:
                raise ValueError(f"member {i} is a batched model: pass single problems, model[b]")
        first = members[0]
        P = first.config["state_dim"]
        for i, m in enumerate(members[1:], 1):
            if m.config["state_dim"] != P:
                raise ValueError(f"member {i} takes {m.config['state_dim']} state columns, member 0 {P}")
            if (m.dtype, m.device) != (first.dtype, first.device):
                raise ValueError(
                    f"member {i} is {m.dtype} on {m.device}, member 0 {first.dtype} on {first.device}"
                )
        counts = Counter(m.rank for m in members)
        top = max(counts.values())
        self.rank: int = min(r for r, c in counts.items() if c == top)
        self.members = members
        #: the members of rank :attr:`rank`, the ones averaged
        self.used = tuple(m for m in members if m.rank == self.rank)

    def __len__(self) -> int:
        return len(self.members)

    def __repr__(self) -> str:
        ranks = [m.rank for m in self.members]
        return f"ConstraintEnsemble(members={len(self)}, rank={self.rank}, member_ranks={ranks})"

    def save(self, directory: str | os.PathLike) -> None:
        """Write the members to ``directory`` (created), one model file each
        (:meth:`LearnedConstraints.save`), and a manifest ``ensemble.json`` naming them and
        their SHA-256, last. Read back with :func:`load_ensemble`.

        A save over an earlier ensemble writes its members under new names and replaces the
        manifest atomically, and only then removes the earlier members: a save that is killed
        leaves the earlier ensemble or the new one, whole, never a mix. Saves to one folder
        from several processes take turns (a lock in the folder)."""
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        with dir_lock(directory):
            remove_stale(directory)  # of saves that were killed
            tag = secrets.token_hex(4)
            names = [f"member_{k}-{tag}.pt" for k in range(len(self.members))]
            digests = [m.save(directory / name) for m, name in zip(self.members, names, strict=True)]
            manifest = {"format": _FORMAT, "version": 2, "members": names, "sha256": digests}
            text = (json.dumps(manifest, indent=1) + "\n").encode()
            atomic_write(directory / _MANIFEST, lambda f: f.write(text))
            for old in directory.glob("member_*.pt"):  # earlier saves' members
                if old.name not in names:
                    with contextlib.suppress(OSError):
                        old.unlink()

    @property
    def dtype(self) -> torch.dtype:
        return self.members[0].dtype

    @property
    def device(self) -> torch.device:
        return self.members[0].device

    def _member_projections(self, X: Any) -> Tensor:
        """``N_k(x)`` of the :attr:`used` members, ``(K, N, Q, Q)``."""
        return torch.stack([m.projection(X) for m in self.used])

    @torch.no_grad()
    def mean_projection(self, X: Any) -> Tensor:
        """``mean_k N_k(x)`` over :attr:`used`, ``(N, Q, Q)``: symmetric, eigenvalues in
        ``[0, 1]``, in general not a projector."""
        return self._member_projections(X).mean(0)

    def _nearest(self, mean: Tensor) -> Tensor:
        """The rank-``Q - S`` projector nearest ``mean``: its ``Q - S`` leading eigenvectors."""
        V = torch.linalg.eigh(mean)[1][..., self.rank :]
        return V @ V.transpose(-1, -2)

    @torch.no_grad()
    def projection(self, X: Any) -> Tensor:
        """Eq. (3) of the ensemble: the rank-``Q - S`` projector nearest the mean, ``(N, Q, Q)``."""
        return self._nearest(self.mean_projection(X))

    @torch.no_grad()
    def constraint(self, X: Any) -> Tensor:
        """Orthonormal rows ``(N, S, Q)`` of the ensemble's row space (``I - N = A^T A``): the
        ``S`` trailing eigenvectors of the mean projection. For Algorithm 1 members these are
        not ``Lam Phi`` itself but span the same space (the projection is the same)."""
        vecs = torch.linalg.eigh(self.mean_projection(X))[1]  # ascending eigenvalues
        return vecs[..., : self.rank].transpose(-1, -2)

    @torch.no_grad()
    def null_space_component(self, X: Any) -> Tensor:
        """``mean_k u~_ns,k(x)`` over :attr:`used` (step 1, eq. 6), ``(N, Q)``."""
        return torch.stack([m.null_space_component(X) for m in self.used]).mean(0)

    @torch.no_grad()
    def spread(self, X: Any) -> Tensor:
        """The members' disagreement ``(N,)``: ``mean_k ||N_k(x) - N(x)||_F / sqrt(2)``, the
        ensemble's ``N`` as in :meth:`projection` (for one-dimensional null spaces about the
        sine of the angle between a member's and the ensemble's null direction)."""
        Ns = self._member_projections(X)
        N = self._nearest(Ns.mean(0))
        return (Ns - N).square().sum((-1, -2)).sqrt().mean(0) / 2**0.5


def learn_ensemble(
    X: Any, U: Any, members: int = 6, *, seeds: Sequence[int] | None = None, **options: Any
) -> ConstraintEnsemble:
    """:func:`~torch_constraints.learn_constraints` once per seed, as a :class:`ConstraintEnsemble`.

    Args:
        X, U: one problem's states ``(N, P)`` and actions ``(N, Q)``.
        members: number of members (seeds ``0 .. members - 1``) unless ``seeds`` is given.
        seeds: the members' seeds (k-means centres, restarts, validation split).
        **options: passed to every :func:`~torch_constraints.learn_constraints` call (not
            ``seed``). With ``log_dir``, member ``s`` logs to the run ``{run_name}-seed{s}``
            (``run_name`` defaults to a time stamp and ``-ensemble``).

    Example:
        >>> from torch_constraints.systems import toy
        >>> d = toy.generate("linear", 150, seed=1)[0]
        >>> ens = learn_ensemble(d.X, d.U, members=2)
        >>> ens.rank, ens.projection(d.X[:3]).shape
        (1, torch.Size([3, 2, 2]))
    """
    if "seed" in options:
        raise TypeError("learn_ensemble sets each member's seed: pass seeds=[...] instead of seed=")
    if seeds is None:
        if isinstance(members, bool) or not isinstance(members, int) or members < 1:
            raise ValueError(f"members must be an int >= 1, got {members!r}")
        seeds = range(members)
    seeds = list(seeds)
    if not seeds:
        raise ValueError("seeds is empty")
    if torch.as_tensor(X).ndim != 2:
        raise ValueError("learn_ensemble takes one problem: X (N, P)")
    if options.get("log_dir") is None:
        return ConstraintEnsemble(learn_constraints(X, U, seed=s, **options) for s in seeds)
    base = options.pop("run_name", None) or time.strftime("%Y%m%d-%H%M%S") + "-ensemble"
    return ConstraintEnsemble(
        learn_constraints(X, U, seed=s, run_name=f"{base}-seed{s}", **options) for s in seeds
    )


def load_ensemble(
    directory: str | os.PathLike, map_location=None, features: Callable | None = None
) -> ConstraintEnsemble:
    """Read an ensemble written by :meth:`ConstraintEnsemble.save`: every member through
    :func:`~torch_constraints.load` (its checks included; ``features`` for Algorithm 1 members).
    A directory without a valid manifest, or a missing or bad member file, or one whose
    SHA-256 is not the manifest's, raises ``ValueError`` (``FileNotFoundError`` for a missing
    directory) naming it."""
    directory = Path(directory)
    if not directory.exists():
        raise FileNotFoundError(f"no ensemble directory at {directory}")
    if not directory.is_dir():
        raise ValueError(f"{directory} is a file, not an ensemble folder (a single model: use load())")
    path = directory / _MANIFEST
    try:
        manifest = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise ValueError(f"{directory} has no readable {_MANIFEST} ({type(e).__name__}: {e})") from None
    if not isinstance(manifest, dict):
        manifest = {}
    names = manifest.get("members")
    if (
        manifest.get("format") != _FORMAT
        or not isinstance(names, list)
        or not names
        or not all(isinstance(n, str) and Path(n).name == n for n in names)
    ):
        raise ValueError(f"{path} is not a torch_constraints ensemble manifest")
    digests = manifest.get("sha256", [None] * len(names))
    if not isinstance(digests, list) or len(digests) != len(names):
        raise ValueError(f"{path} is not a torch_constraints ensemble manifest (its sha256 list)")
    members = []
    for name, digest in zip(names, digests, strict=True):
        if not (directory / name).is_file():
            raise ValueError(f"{directory}: member file {name} named in {_MANIFEST} is missing")
        model, _ = load_checked(directory / name, map_location, features, digest)
        members.append(model)
    return ConstraintEnsemble(members)
