"""Planar three-link arm of Lin, Ray & Howard (ICRA 2017), Sec. IV-B, with ground truth.

State ``x = q`` (3 joint angles), action ``u = qdot``. Task coordinates ``r = (x, z, psi)``
of the end effector (see :mod:`torch_constraints.kinematics`; ``psi = q1 + q2 + q3``,
measured from +x toward +z). A task controls two of them, chosen by the paper's
selection matrix ``Lambda`` (:data:`SELECTIONS`); the constraint is
``A(q) = Lambda_rows J(q)`` (Sx3, the non-zero rows of ``Lambda J``), and the observed
action is

    u = A^+ b + N pi,     N = I - A^+ A,

with the task policy ``b = gain * (r*_sel - r_sel)`` (linear point attractor in the
controlled coordinates, target ``r*`` drawn once per trajectory) and the null-space policy
``pi = -L (q - q*)`` with ``L = I`` and comfort posture ``q* = 0``. States follow
``q <- q + dt * u`` (explicit Euler).

Choices not given in the paper: link lengths 1, 1, 0.5 (in the URDF); ``gain = 1`` and
``dt = 0.05``: ``A u = b`` makes the controlled coordinates' error shrink by about
``1 - gain*dt = 0.95`` per step, so 50 steps cover ~92% of the way to the target
(``0.95**50 ~ 0.077``), and the joint motion per step stays small, well inside Euler's
stability range (``gain * dt < 2``). Joint limits are not enforced.
Why not ``dt = 0.1`` (99.5% of the way): the arm then spends the end of every trajectory
almost at rest, where ``u_ns = N pi ~ 0`` carries no information on ``N`` while NPPE (eq. 14,
weighted by ``pi``, which is large there) is dominated by exactly those points, and
Algorithm 2's test NPPE rises (design notes, "Δt of the planar arm data").
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache

import torch

from torch_constraints.kinematics import KinematicChain
from torch_constraints.systems._euler import TrajectoryData, as_generator, euler_records
from torch_constraints.systems._urdf import MISSING_HINT, default_urdf

__all__ = [
    "DEFAULT_URDF",
    "PAPER_SELECTIONS",
    "SELECTIONS",
    "PlanarArm",
    "PlanarArmData",
    "selection_rows",
    "true_constraint",
    "true_projection",
]

#: The project's URDF of the arm (repository ``urdf/planar_3link.urdf``), shipped as package data
#: (:func:`torch_constraints.systems.urdf_path` ``("planar_3link")``): a filesystem path.
DEFAULT_URDF = default_urdf("planar_3link")

#: The paper's 3x3 selection matrices Lambda over task coordinates (x, z, psi), and ``"x"``, a
#: one-dimensional task (a two-dimensional null space, beyond the paper).
SELECTIONS: dict[str, torch.Tensor] = {
    "xz": torch.tensor([[1.0, 0, 0], [0, 1, 0], [0, 0, 0]], dtype=torch.float64),
    "xpsi": torch.tensor([[1.0, 0, 0], [0, 0, 0], [0, 0, 1]], dtype=torch.float64),
    "zpsi": torch.tensor([[0.0, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=torch.float64),
    "x": torch.tensor([[1.0, 0, 0], [0, 0, 0], [0, 0, 0]], dtype=torch.float64),
}
#: The paper's three task spaces (Table II, Fig. 5).
PAPER_SELECTIONS = ("xz", "xpsi", "zpsi")

#: Paper's sampling ranges: start q ~ U[0,10deg] x U[90,100deg] x U[0,10deg];
#: targets r*_x ~ U[-1, 1], r*_z ~ U[0, 2], r*_psi ~ U[0, pi].
START_LOW = (0.0, math.radians(90.0), 0.0)
START_HIGH = (math.radians(10.0), math.radians(100.0), math.radians(10.0))
TARGET_LOW = (-1.0, 0.0, 0.0)
TARGET_HIGH = (1.0, 2.0, math.pi)


def _selection_index(selection: str) -> list[int]:
    if selection not in SELECTIONS:
        raise ValueError(f"unknown selection '{selection}'; choose from {list(SELECTIONS)}")
    return [i for i in range(3) if SELECTIONS[selection][i].abs().sum() > 0]


def selection_rows(selection: str) -> torch.Tensor:
    """(S, 3) the non-zero rows of ``SELECTIONS[selection]`` (so ``A = rows @ J``)."""
    idx = _selection_index(selection)
    return SELECTIONS[selection][idx].clone()


@dataclass
class PlanarArmData(TrajectoryData):
    """Generated data; ``M = n_traj * n_steps`` points ordered trajectory-major.

    Attributes (float tensors unless noted):
        X: (M, 3) states q.          U: (M, 3) actions qdot = u_ts + u_ns.
        A: (M, 2, 3) true constraint matrices.  N: (M, 3, 3) projectors I - A^+ A.
        pi: (M, 3) null-space policy.  u_ns: (M, 3) = N pi.  u_ts: (M, 3) = A^+ b.
        b: (M, 2) task policy (velocity of the controlled task coordinates).
        r: (M, 3) task coordinates (x, z, psi) at X.
        r_target: (n_traj, 3) per-trajectory targets (all three drawn; only the
            selected coordinates are used).
        traj: (M,) long trajectory index; step: (M,) long time index within it.
        q_traj: (n_traj, n_steps + 1, 3) full state trajectories (incl. final state).
        selection, Lambda (3, 3), gain, dt: generation settings.
    """

    selection: str
    Lambda: torch.Tensor
    gain: float
    dt: float


class PlanarArm:
    """Kinematic simulation of the planar three-link arm under operational-space control.

    Args:
        urdf: URDF path or XML (default :data:`DEFAULT_URDF`); end link ``end_effector``.
        gain: task-policy gain (the paper's scaling factor), ``b = gain * (r* - r)``.
        dt: Euler time step.
        L: (3, 3) null-space policy gain (default identity).
        q_comfort: (3,) comfort posture ``q*`` (default zeros).
    """

    def __init__(
        self,
        urdf: str | os.PathLike | None = None,
        gain: float = 1.0,
        dt: float = 0.05,
        L: torch.Tensor | None = None,
        q_comfort: torch.Tensor | None = None,
        dtype: torch.dtype = torch.float64,
        device: torch.device | str | None = None,
    ):
        if urdf is None:
            if not DEFAULT_URDF.is_file():
                raise FileNotFoundError(
                    f"default arm URDF not found at {DEFAULT_URDF} ({MISSING_HINT}); pass urdf= explicitly"
                )
            urdf = DEFAULT_URDF
        self.chain = KinematicChain(urdf, "end_effector", dtype=dtype, device=device)
        if self.chain.n_joints != 3:
            raise ValueError(f"expected a 3-joint arm, got joints {self.chain.joint_names}")
        self.dtype, self.device = dtype, self.chain.device
        self.gain = float(gain)
        self.dt = float(dt)
        kw = dict(dtype=dtype, device=self.device)
        self.L = torch.eye(3, **kw) if L is None else torch.as_tensor(L, **kw)
        self.q_comfort = torch.zeros(3, **kw) if q_comfort is None else torch.as_tensor(q_comfort, **kw)

    # -------------------------------------------------------------- ground truth
    def task(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(r, J)``: task coordinates (M, 3) = (x, z, psi) and Jacobian (M, 3, 3)."""
        return self.chain.planar_task(q)

    def constraint(self, q: torch.Tensor, selection: str) -> torch.Tensor:
        """(M, 2, 3) true constraint ``A = Lambda_rows J(q)`` for states ``q`` (M, 3)."""
        return self.chain.planar_jacobian(q)[:, _selection_index(selection)]

    def projection(self, q: torch.Tensor, selection: str) -> torch.Tensor:
        """(M, 3, 3) true null-space projector ``N = I - A^+ A``."""
        A = self.constraint(q, selection)
        return torch.eye(3, dtype=A.dtype, device=A.device) - torch.linalg.pinv(A) @ A

    def null_space_policy(self, q: torch.Tensor) -> torch.Tensor:
        """(M, 3) ``pi = -L (q - q*)``."""
        q = self.chain.as_batch(q)
        return -(q - self.q_comfort) @ self.L.T

    def task_policy(self, q: torch.Tensor, r_target: torch.Tensor, selection: str) -> torch.Tensor:
        """(M, 2) ``b = gain (r*_sel - r_sel)``; ``r_target`` is (M, 3) or (3,)."""
        idx = _selection_index(selection)
        r = self.chain.planar_pose(q)
        r_target = torch.as_tensor(r_target, dtype=self.dtype, device=self.device)
        return self.gain * (r_target[..., idx] - r[:, idx])

    def policy(
        self,
        q: torch.Tensor,
        r_target: torch.Tensor,
        selection: str,
        constraint: Callable[[torch.Tensor], torch.Tensor] | None = None,
    ) -> dict[str, torch.Tensor]:
        """Operational-space action at states ``q`` (M, 3).

        ``constraint`` (q -> A of shape (M, 2, 3)) replaces the true constraint, keeping the
        same b and pi. b is in the true selected coordinates, so this is only meaningful for an
        A whose rows are those coordinates' Jacobian rows in order; learnt rows are any
        orthonormal basis of the task space — replay learnt models with
        :mod:`torch_constraints.control` instead. Returns a dict with ``u, A, N, pi, b, u_ts,
        u_ns`` and the task coordinates ``r`` (M, 3) at ``q``.
        """
        q = self.chain.as_batch(q)
        idx = _selection_index(selection)
        r, J = self.task(q)  # one FK pass gives both
        A = J[:, idx] if constraint is None else constraint(q)
        A_pinv = torch.linalg.pinv(A)
        N = torch.eye(3, dtype=A.dtype, device=A.device) - A_pinv @ A
        r_target = torch.as_tensor(r_target, dtype=self.dtype, device=self.device)
        b = self.gain * (r_target[..., idx] - r[:, idx])
        pi = self.null_space_policy(q)
        u_ts = (A_pinv @ b.unsqueeze(-1)).squeeze(-1)
        u_ns = (N @ pi.unsqueeze(-1)).squeeze(-1)
        return {
            "u": u_ts + u_ns, "A": A, "N": N, "pi": pi, "b": b, "u_ts": u_ts, "u_ns": u_ns, "r": r
        }  # fmt: skip

    # -------------------------------------------------------------- sampling
    def _uniform(self, n: int, low, high, generator: torch.Generator | None) -> torch.Tensor:
        lo = torch.tensor(low, dtype=torch.float64)
        hi = torch.tensor(high, dtype=torch.float64)
        x = lo + (hi - lo) * torch.rand(n, 3, dtype=torch.float64, generator=generator)
        return x.to(dtype=self.dtype, device=self.device)

    def sample_start(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """(n, 3) start states from the paper's ranges (radians)."""
        return self._uniform(n, START_LOW, START_HIGH, generator)

    def sample_targets(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """(n, 3) task targets (x*, z*, psi*) from the paper's ranges."""
        return self._uniform(n, TARGET_LOW, TARGET_HIGH, generator)

    # -------------------------------------------------------------- simulation
    def rollout(
        self,
        q0: torch.Tensor,
        r_target: torch.Tensor,
        selection: str,
        n_steps: int = 50,
        constraint: Callable[[torch.Tensor], torch.Tensor] | None = None,
    ) -> PlanarArmData:
        """Simulate ``n_steps`` Euler steps from ``q0`` (T, 3) towards ``r_target`` (T, 3).

        All T trajectories advance together (one batched evaluation per step). With a
        ``constraint`` callable the motion uses it instead of the true A (see
        :meth:`policy`); the returned A, N, u_ts, u_ns are then those of that model.
        """
        if n_steps < 1:
            raise ValueError(f"n_steps must be >= 1, got {n_steps}")
        q = self.chain.as_batch(q0)
        T = q.shape[0]
        r_target = torch.as_tensor(r_target, dtype=self.dtype, device=self.device)
        r_target = r_target.expand(T, 3).clone()
        stack, q_traj = euler_records(
            lambda q: self.policy(q, r_target, selection, constraint), q, n_steps, self.dt
        )

        X = stack("X")
        ar = torch.arange(T, device=self.device)
        return PlanarArmData(
            X=X,
            U=stack("u"),
            A=stack("A"),
            N=stack("N"),
            pi=stack("pi"),
            u_ns=stack("u_ns"),
            u_ts=stack("u_ts"),
            b=stack("b"),
            r=stack("r"),
            r_target=r_target,
            traj=ar.repeat_interleave(n_steps),
            step=torch.arange(n_steps, device=self.device).repeat(T),
            q_traj=q_traj,
            selection=selection,
            Lambda=SELECTIONS[selection].to(dtype=self.dtype, device=self.device),
            gain=self.gain,
            dt=self.dt,
        )

    def generate(
        self,
        selection: str,
        n_traj: int = 50,
        n_steps: int = 50,
        seed: int | torch.Generator | None = 0,
    ) -> PlanarArmData:
        """Paper's data set: ``n_traj`` trajectories of ``n_steps`` steps, random start
        states and one random target each, under the true constraint ``selection``.

        ``seed``: int (reproducible), a ``torch.Generator``, or None (global RNG).
        """
        _selection_index(selection)
        gen = as_generator(seed)
        q0 = self.sample_start(n_traj, gen)
        targets = self.sample_targets(n_traj, gen)
        return self.rollout(q0, targets, selection, n_steps)


@lru_cache(maxsize=1)
def _default_arm() -> PlanarArm:
    return PlanarArm()


def true_constraint(q: torch.Tensor, selection: str, arm: PlanarArm | None = None) -> torch.Tensor:
    """(M, 2, 3) true A at states ``q`` (M, 3) (default arm: the project's URDF)."""
    return (arm or _default_arm()).constraint(q, selection)


def true_projection(q: torch.Tensor, selection: str, arm: PlanarArm | None = None) -> torch.Tensor:
    """(M, 3, 3) true null-space projector ``I - A^+ A`` at states ``q`` (M, 3)."""
    return (arm or _default_arm()).projection(q, selection)
