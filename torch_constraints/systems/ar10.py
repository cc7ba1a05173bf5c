"""AR10 hand pressing remote-control buttons, Lin, Ray & Howard (ICRA 2017), Sec. IV-C, with ground truth.

State ``x = q = (thumb_rotate, thumb_flex, middle_mcp, middle_pip)`` (rad, the four actuated
joints of ``urdf/ar10.urdf``; ``middle_dip`` follows ``middle_pip`` by its ``<mimic>``), action
``u = qdot``. The task coordinates are the thumb-tip and middle-tip positions (metres, wrist
frame), ``r = (x_t, y_t, z_t, x_m, y_m, z_m)``, with the Jacobian ``Phi = J (6 x 4)``. The
paper's ground truth selects the thumb tip, ``Lambda = [I_3 0] (3 x 6)``, so

    A(q) = Lambda J(q) (3 x 4),    u = A^+ b + N pi,    N = I - A^+ A,

with the task policy ``b = gain * (r* - r_thumb)`` (a point attractor towards a target ``r*``
on the remote, ``gain`` drawn per trajectory: the paper's "speed randomly varied") and the
null-space policy ``pi = -L (q - q*)`` (``L = I``), whose middle-finger part moves the middle
finger to a comfort posture with its tip resting on the remote (its thumb part is removed by
``N``). States follow ``q <- q + dt * u`` (explicit Euler). Joint limits are not enforced.

**Rank.** Only the two thumb joints move the thumb tip, so ``A = [J_thumb 0]`` has 3 rows but
rank 2 (its third singular value is exactly 0), and ``N = diag(0, 0, 1, 1)`` at every state:
the projector onto the null space of A's 2-D row space. ``A^+`` is therefore taken by
``torch.linalg.pinv`` with an explicit ``rtol`` (:data:`PINV_RTOL`), not an inverse of
``A A^T`` (singular). The thumb tip, moved by two joints, reaches only a 2-D surface; its
targets lie on that surface (below) so that ``A u = b`` is exactly attainable at the target.

**Start states.** The paper draws q1 ~ U[-115, -45] deg, q2 ~ U[20, 120] deg, q3 ~ U[0, 80] deg,
q4 ~ U[-100, 60] deg, "randomly within its joint limit", in the convention of its hand
controller, which is not published (its q4 spans 160 deg, twice the URDF's 80 deg of
``middle_pip``). Those intervals are its joint limits, so each is mapped affinely and
order-preserving onto the URDF's ``[lower, upper]`` of the same joint (:func:`paper_to_urdf`;
design notes, "AR10 joint map"):
q1 -> ``thumb_rotate`` [0.85, 2.15], q2 -> ``thumb_flex`` [0.34, 1.5], q3 -> ``middle_mcp``
[0.17, 1.57], q4 -> ``middle_pip`` [0.17, 1.57] rad. A uniform draw stays uniform: start states
are uniform in the URDF's joint limits (the orientation of the map, unknowable from the paper,
does not change that distribution).

**Remote** (:class:`Remote`, wrist frame, metres). The hand is palm-down over a remote lying
on a table: the palm normal (+y) points at the remote, whose button face is the plane
``y = 0.075`` (facing the palm, -y), 0.055 x 0.15 (x in [-0.06, -0.005], z in [0.06, 0.21], long
side along the fingers), 0.018 thick (y in [0.075, 0.093]). Checked by FK over the joint limits
(design notes, "AR10 remote, buttons and targets"): the thumb tip can touch that plane along
a curve across the remote, the middle tip (which moves in a plane of constant x) along a curve
on the remote's long axis. Collisions are not modelled (the middle tip's path to its comfort
posture may cross the face). The thumb's buttons lie on the thumb curve
(:meth:`AR10Hand.thumb_on_face`): temperature *down* at ``thumb_rotate = 1.35`` and *up* at
``thumb_rotate = 1.75`` (their centres: :attr:`Remote.buttons`).

**Targets** (Fig. 6, top row: the demonstrations decrease the temperature): a random point of
the remote that the thumb tip can press, on the "down" side of the keypad: uniform in
``thumb_rotate`` over [1.18, 1.55] rad on the thumb curve: from the remote's thumb-side edge
(x = -0.06) to the midpoint between the buttons. The *up* button, beyond the nearest training
target, is the unseen task of Sec. IV-C's generalisation.

**Comfort posture** of the middle finger: ``middle_mcp = 0.9`` rad and the ``middle_pip`` that
puts its tip on the face (mid-remote, past the buttons along z). Thumb part of ``q*``: the
middle of its limits (removed by ``N``).

Choices not given in the paper: ``dt = 0.05``, 50 steps per trajectory (2.5 time units), gain
``~ U[1, 3]`` per trajectory, ``L = I``. ``A u = b`` shrinks the thumb tip's distance to the
target by about ``1 - gain*dt`` (0.95 .. 0.85) per step: after 50 steps 0.08 .. 3e-4 of it is
left, so slow demonstrations stop short and fast ones arrive (the variety of speeds the paper
asks for); the middle finger's error shrinks by ``1 - dt = 0.95`` per step (0.077 left), so
``u_ns`` stays informative to the end (see :mod:`torch_constraints.systems.planar_arm` on why
trajectories that come to rest hurt NPPE).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import lru_cache

import torch

from torch_constraints.kinematics import KinematicChain
from torch_constraints.systems._euler import TrajectoryData, as_generator, euler_records
from torch_constraints.systems._urdf import MISSING_HINT, default_urdf

__all__ = [
    "DEFAULT_URDF",
    "JOINTS",
    "LAMBDA",
    "PAPER_START_DEG",
    "PINV_RTOL",
    "AR10Data",
    "AR10Hand",
    "Remote",
    "paper_to_urdf",
    "true_constraint",
    "true_projection",
]

#: The project's URDF of the hand (repository ``urdf/ar10.urdf``), shipped as package data
#: (:func:`torch_constraints.systems.urdf_path` ``("ar10")``): a filesystem path.
DEFAULT_URDF = default_urdf("ar10")
#: The joints forming ``q`` (thumb, then middle finger) and the tips forming ``r``.
JOINTS = ("thumb_rotate", "thumb_flex", "middle_mcp", "middle_pip")
TIPS = ("thumb_tip", "middle_tip")
#: The paper's selection matrix (3 x 6): rows x, y, z of the thumb tip.
LAMBDA = torch.cat([torch.eye(3), torch.zeros(3, 3)], 1).to(torch.float64)
#: The paper's start-state ranges (deg), in its controller's joint convention (see module doc).
PAPER_START_DEG = ((-115.0, -45.0), (20.0, 120.0), (0.0, 80.0), (-100.0, 60.0))
#: Relative singular-value cut-off of A^+: A's third singular value is exactly 0.
PINV_RTOL = 1e-10

FACE_Y = 0.075
#: ``thumb_rotate`` of the two buttons' centres on the thumb curve.
BUTTON_ROTATE = {"down": 1.35, "up": 1.75}
#: ``thumb_rotate`` range of the training targets (the remote's edge to the buttons' midpoint).
TARGET_ROTATE = (1.18, 1.55)
GAIN_RANGE = (1.0, 3.0)
COMFORT_MCP = 0.9


def paper_to_urdf(q_deg: torch.Tensor, limits: torch.Tensor) -> torch.Tensor:
    """Map angles in the paper's convention (deg, ``(..., 4)``) to URDF joint angles (rad).

    Affine and order-preserving per joint: the paper's interval :data:`PAPER_START_DEG` of joint
    ``i`` goes onto ``limits[i] = [lower, upper]`` (rad) of the URDF joint :data:`JOINTS` ``[i]``.
    """
    q_deg = torch.as_tensor(q_deg, dtype=limits.dtype, device=limits.device)
    src = torch.tensor(PAPER_START_DEG, dtype=limits.dtype, device=limits.device)
    t = (q_deg - src[:, 0]) / (src[:, 1] - src[:, 0])
    return limits[:, 0] + t * (limits[:, 1] - limits[:, 0])


@dataclass
class Remote:
    """The remote control: a box in the wrist frame (metres) whose face ``y = face_y`` (normal
    -y, towards the palm) carries the buttons.

    Attributes:
        face_y: the face's plane.  thickness: the box spans ``y`` in ``[face_y, face_y + thickness]``.
        x, z: ``(low, high)`` extents of the face.
        buttons: ``{name: (3,) centre}`` on the face, where the thumb tip can press them.
        button_size: side of the (square) buttons.
    """

    face_y: float
    thickness: float
    x: tuple[float, float]
    z: tuple[float, float]
    buttons: dict[str, torch.Tensor] = field(default_factory=dict)
    button_size: float = 0.008

    def contains(self, p: torch.Tensor, tol: float = 1e-9) -> torch.Tensor:
        """``(M,)`` bool: points ``p (M, 3)`` on the face (within ``tol`` of its plane)."""
        return (
            ((p[:, 1] - self.face_y).abs() <= tol)
            & (p[:, 0] >= self.x[0] - tol) & (p[:, 0] <= self.x[1] + tol)
            & (p[:, 2] >= self.z[0] - tol) & (p[:, 2] <= self.z[1] + tol)
        )  # fmt: skip


@dataclass
class AR10Data(TrajectoryData):
    """Generated data; ``M = n_traj * n_steps`` points ordered trajectory-major.

    Attributes (float tensors unless noted):
        X: (M, 4) states q.          U: (M, 4) actions qdot = u_ts + u_ns.
        A: (M, 3, 4) true constraint matrices (rank 2).  N: (M, 4, 4) projectors I - A^+ A.
        pi: (M, 4) null-space policy.  u_ns: (M, 4) = N pi.  u_ts: (M, 4) = A^+ b.
        b: (M, 3) task policy (thumb-tip velocity).
        r: (M, 6) tip positions (thumb x, y, z, middle x, y, z) at X.
        r_target: (n_traj, 3) per-trajectory thumb-tip targets on the remote.
        gain: (n_traj,) per-trajectory task gains.
        traj: (M,) long trajectory index; step: (M,) long time index within it.
        q_traj: (n_traj, n_steps + 1, 4) full state trajectories (incl. final state).
        Lambda (3, 6), dt: generation settings.
    """

    gain: torch.Tensor
    Lambda: torch.Tensor
    dt: float


class AR10Hand:
    """Kinematic simulation of the AR10's thumb and middle finger under operational-space control.

    Args:
        urdf: URDF path or XML (default :data:`DEFAULT_URDF`); joints :data:`JOINTS`, tips
            ``thumb_tip`` and ``middle_tip``; other actuated joints at ``q_fixed`` (0).
        dt: Euler time step.
        gain_range: ``(low, high)`` of the per-trajectory task gain, ``b = gain (r* - r)``.
        L: (4, 4) null-space policy gain (default identity).
        q_comfort: (4,) comfort posture ``q*`` (default: see the module docstring).
    """

    def __init__(
        self,
        urdf: str | os.PathLike | None = None,
        dt: float = 0.05,
        gain_range: tuple[float, float] = GAIN_RANGE,
        L: torch.Tensor | None = None,
        q_comfort: torch.Tensor | None = None,
        dtype: torch.dtype = torch.float64,
        device: torch.device | str | None = None,
    ):
        if urdf is None:
            if not DEFAULT_URDF.is_file():
                raise FileNotFoundError(
                    f"default AR10 URDF not found at {DEFAULT_URDF} ({MISSING_HINT}); pass urdf="
                )
            urdf = DEFAULT_URDF
        self.chain = KinematicChain(urdf, list(TIPS), joints=list(JOINTS), dtype=dtype, device=device)
        self.dtype, self.device = dtype, self.chain.device
        self.dt = float(dt)
        self.gain_range = (float(gain_range[0]), float(gain_range[1]))
        kw = dict(dtype=dtype, device=self.device)
        self.L = torch.eye(4, **kw) if L is None else torch.as_tensor(L, **kw)
        self.Lambda = LAMBDA.to(**kw)
        self.limits = self.chain.limits
        self.q_comfort = self._comfort() if q_comfort is None else torch.as_tensor(q_comfort, **kw)
        self.remote = Remote(
            face_y=FACE_Y,
            thickness=0.018,
            x=(-0.06, -0.005),
            z=(0.06, 0.21),
            buttons={k: self.thumb_on_face(torch.tensor([v], **kw))[1][0] for k, v in BUTTON_ROTATE.items()},
        )

    # -------------------------------------------------------------- geometry helpers
    def _q(self, *cols) -> torch.Tensor:
        """(n, 4) states from four columns (scalars or (n,) tensors)."""
        cols = [torch.as_tensor(c, dtype=self.dtype, device=self.device).reshape(-1) for c in cols]
        n = max(c.numel() for c in cols)
        return torch.stack([c.expand(n) for c in cols], 1)

    def _on_face(self, q_of: Callable[[torch.Tensor], torch.Tensor], coord: int, lo, hi) -> torch.Tensor:
        """Bisection for joint values ``v`` in ``[lo, hi]`` (tensors) that put coordinate
        ``coord`` of the tips ``r`` of ``q_of(v)`` on the face plane; it must fall with ``v``.

        Raises ``ValueError`` where the bracket does not contain a crossing (out of reach).
        """
        f = lambda v: self.chain.position(q_of(v))[:, coord] - FACE_Y  # noqa: E731
        if not bool(((f(lo) >= 0) & (f(hi) <= 0)).all()):
            raise ValueError("the tip cannot reach the remote's face in this joint range")
        for _ in range(60):  # 2^-60 of a ~1 rad bracket: below float64 resolution
            mid = 0.5 * (lo + hi)
            above = f(mid) > 0
            lo, hi = torch.where(above, mid, lo), torch.where(above, hi, mid)
        return 0.5 * (lo + hi)

    def _comfort(self) -> torch.Tensor:
        """Thumb at mid-limits; ``middle_mcp = 0.9`` and the ``middle_pip`` in [0.8, upper] (where
        the tip's y falls with it, by FK) that puts the middle tip on the face."""
        mid = self.limits.mean(1)
        kw = dict(dtype=self.dtype, device=self.device)
        pip = self._on_face(
            lambda v: self._q(mid[0], mid[1], COMFORT_MCP, v),
            4,
            torch.tensor([0.8], **kw),
            self.limits[3, 1:].clone(),
        )
        return torch.cat([mid[:2], torch.tensor([COMFORT_MCP], **kw), pip])

    def thumb_on_face(self, rotate: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(q_thumb (n, 2), p (n, 3))``: for each ``thumb_rotate`` value, the ``thumb_flex``
        that puts the thumb tip on the remote's face plane, and that tip position.

        The tip's y falls monotonically with ``thumb_flex`` over its limits (FK), so the
        crossing is unique and found by bisection; ``ValueError`` if the tip cannot reach it.
        """
        rotate = torch.as_tensor(rotate, dtype=self.dtype, device=self.device).reshape(-1)
        qm = self.q_comfort[2:]  # the middle finger does not move the thumb tip

        def q_of(flex):
            return self._q(rotate, flex, qm[0], qm[1])

        lo, hi = (torch.full_like(rotate, v) for v in self.limits[1].tolist())
        flex = self._on_face(q_of, 1, lo, hi)
        return torch.stack([rotate, flex], 1), self.chain.position(q_of(flex))[:, :3]

    # -------------------------------------------------------------- ground truth
    def task(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(r, J)``: tip positions (M, 6) (thumb x, y, z, middle x, y, z) and ``Phi = J`` (M, 6, 4)."""
        q = self.chain.as_batch(q)
        T, Jfull = self.chain.transforms_and_jacobian(q)
        J = Jfull.reshape(q.shape[0], 2, 6, 4)[:, :, :3].reshape(q.shape[0], 6, 4)
        return T[..., :3, 3].reshape(q.shape[0], 6), J

    def thumb_task(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(r_thumb (M, 3), J_thumb (M, 3, 4))``: the thumb-tip rows of :meth:`task`."""
        r, J = self.task(q)
        return r[:, :3], J[:, :3]

    def constraint(self, q: torch.Tensor) -> torch.Tensor:
        """(M, 3, 4) true constraint ``A = Lambda J(q)`` (rank 2)."""
        return self.Lambda @ self.task(q)[1]

    def projection(self, q: torch.Tensor) -> torch.Tensor:
        """(M, 4, 4) true null-space projector ``N = I - A^+ A`` (``= diag(0, 0, 1, 1)``)."""
        A = self.constraint(q)
        return torch.eye(4, dtype=A.dtype, device=A.device) - torch.linalg.pinv(A, rtol=PINV_RTOL) @ A

    def null_space_policy(self, q: torch.Tensor) -> torch.Tensor:
        """(M, 4) ``pi = -L (q - q*)``."""
        q = self.chain.as_batch(q)
        return -(q - self.q_comfort) @ self.L.T

    def policy(
        self,
        q: torch.Tensor,
        r_target: torch.Tensor,
        gain: torch.Tensor | float,
        constraint: Callable[[torch.Tensor], torch.Tensor] | None = None,
    ) -> dict[str, torch.Tensor]:
        """Operational-space action at states ``q`` (M, 4) towards thumb-tip targets ``r_target``
        ((M, 3) or (3,)) with gains ``gain`` ((M,) or scalar).

        ``constraint`` (q -> (M, 3, 4)) replaces the true A, keeping b and pi; b is the thumb-tip
        velocity, so it is meaningful only for an A whose rows are the thumb-tip Jacobian's
        (replay learnt models with :mod:`torch_constraints.control`). Returns a dict with
        ``u, A, N, pi, b, u_ts, u_ns`` and the tip positions ``r`` (M, 6) at ``q``.
        """
        q = self.chain.as_batch(q)
        r, J = self.task(q)  # one FK pass gives both
        A = self.Lambda @ J if constraint is None else constraint(q)
        A_pinv = torch.linalg.pinv(A, rtol=PINV_RTOL)
        N = torch.eye(4, dtype=A.dtype, device=A.device) - A_pinv @ A
        r_target = torch.as_tensor(r_target, dtype=self.dtype, device=self.device)
        gain = torch.as_tensor(gain, dtype=self.dtype, device=self.device)
        b = gain.reshape(-1, 1) * (r_target - r[:, :3])
        pi = self.null_space_policy(q)
        u_ts = (A_pinv @ b.unsqueeze(-1)).squeeze(-1)
        u_ns = (N @ pi.unsqueeze(-1)).squeeze(-1)
        return {
            "u": u_ts + u_ns, "A": A, "N": N, "pi": pi, "b": b, "u_ts": u_ts, "u_ns": u_ns, "r": r
        }  # fmt: skip

    # -------------------------------------------------------------- sampling
    def sample_start(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """(n, 4) start states: the paper's ranges, mapped onto the URDF limits (uniform in them)."""
        u = torch.rand(n, 4, dtype=torch.float64, generator=generator)
        src = torch.tensor(PAPER_START_DEG, dtype=torch.float64)
        q_deg = src[:, 0] + (src[:, 1] - src[:, 0]) * u
        return paper_to_urdf(q_deg.to(dtype=self.dtype, device=self.device), self.limits)

    def sample_targets(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """(n, 3) thumb-tip targets: random points of the remote's face on the "down" side of the
        keypad that the thumb tip can reach (``thumb_rotate ~ U(TARGET_ROTATE)`` on the curve)."""
        lo, hi = TARGET_ROTATE
        rot = lo + (hi - lo) * torch.rand(n, dtype=torch.float64, generator=generator)
        return self.thumb_on_face(rot.to(dtype=self.dtype, device=self.device))[1]

    def sample_gains(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """(n,) task gains ``~ U(gain_range)``: each trajectory's speed."""
        lo, hi = self.gain_range
        g = lo + (hi - lo) * torch.rand(n, dtype=torch.float64, generator=generator)
        return g.to(dtype=self.dtype, device=self.device)

    # -------------------------------------------------------------- simulation
    def rollout(
        self,
        q0: torch.Tensor,
        r_target: torch.Tensor,
        gain: torch.Tensor | float,
        n_steps: int = 50,
        constraint: Callable[[torch.Tensor], torch.Tensor] | None = None,
    ) -> AR10Data:
        """Simulate ``n_steps`` Euler steps from ``q0`` (T, 4) towards ``r_target`` (T, 3) with
        gains ``gain`` (T,) (or shared values); all trajectories advance together."""
        if n_steps < 1:
            raise ValueError(f"n_steps must be >= 1, got {n_steps}")
        q = self.chain.as_batch(q0)
        T = q.shape[0]
        kw = dict(dtype=self.dtype, device=self.device)
        r_target = torch.as_tensor(r_target, **kw).expand(T, 3).clone()
        gain = torch.as_tensor(gain, **kw).reshape(-1).expand(T).clone()
        stack, q_traj = euler_records(
            lambda q: self.policy(q, r_target, gain, constraint), q, n_steps, self.dt
        )

        ar = torch.arange(T, device=self.device)
        return AR10Data(
            X=stack("X"),
            U=stack("u"),
            A=stack("A"),
            N=stack("N"),
            pi=stack("pi"),
            u_ns=stack("u_ns"),
            u_ts=stack("u_ts"),
            b=stack("b"),
            r=stack("r"),
            r_target=r_target,
            gain=gain,
            traj=ar.repeat_interleave(n_steps),
            step=torch.arange(n_steps, device=self.device).repeat(T),
            q_traj=q_traj,
            Lambda=self.Lambda.clone(),
            dt=self.dt,
        )

    def generate(
        self, n_traj: int = 100, n_steps: int = 50, seed: int | torch.Generator | None = 0
    ) -> AR10Data:
        """Paper's data set: ``n_traj`` trajectories of ``n_steps`` steps, each with a random
        start state, target on the remote and gain.

        ``seed``: int (reproducible), a ``torch.Generator``, or None (global RNG).
        """
        gen = as_generator(seed)
        q0 = self.sample_start(n_traj, gen)
        targets = self.sample_targets(n_traj, gen)
        gains = self.sample_gains(n_traj, gen)
        return self.rollout(q0, targets, gains, n_steps)

    def generate_many(self, seeds: list[int], n_traj: int = 100, n_steps: int = 50) -> list[AR10Data]:
        """``[generate(n_traj, n_steps, seed) for seed in seeds]`` (the same draws per seed),
        with all ``len(seeds) * n_traj`` trajectories simulated in one batched rollout."""
        q0, targets, gains = [], [], []
        for seed in seeds:
            gen = torch.Generator().manual_seed(int(seed))
            q0.append(self.sample_start(n_traj, gen))
            targets.append(self.sample_targets(n_traj, gen))
            gains.append(self.sample_gains(n_traj, gen))
        d = self.rollout(torch.cat(q0), torch.cat(targets), torch.cat(gains), n_steps)
        out, M = [], n_traj * n_steps
        for k in range(len(seeds)):
            pts, trj = slice(k * M, (k + 1) * M), slice(k * n_traj, (k + 1) * n_traj)
            fields = {
                f: getattr(d, f)[pts] for f in ("X", "U", "A", "N", "pi", "u_ns", "u_ts", "b", "r", "step")
            }
            out.append(
                AR10Data(
                    **fields,
                    r_target=d.r_target[trj],
                    gain=d.gain[trj],
                    traj=d.traj[pts] - k * n_traj,
                    q_traj=d.q_traj[trj],
                    Lambda=d.Lambda,
                    dt=d.dt,
                )
            )
        return out


@lru_cache(maxsize=1)
def _default_hand() -> AR10Hand:
    return AR10Hand()


def true_constraint(q: torch.Tensor, hand: AR10Hand | None = None) -> torch.Tensor:
    """(M, 3, 4) true A at states ``q`` (M, 4) (default hand: the project's URDF)."""
    return (hand or _default_hand()).constraint(q)


def true_projection(q: torch.Tensor, hand: AR10Hand | None = None) -> torch.Tensor:
    """(M, 4, 4) true null-space projector ``I - A^+ A`` at states ``q`` (M, 4)."""
    return (hand or _default_hand()).projection(q)
