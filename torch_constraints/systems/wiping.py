"""A 7-DoF arm wiping a tilted surface: the KUKA LBR iiwa of ``pybullet_data`` (a description
the project did not write, :mod:`~torch_constraints.systems.robots`) in the setting of the
constraint-consistent-learning demonstrations (issue 23).

Per trial a plane through a point ``c`` with unit normal ``n`` (roll and pitch within ±30°) and
in-plane axes ``e1``, ``e2``. The constraint rows (eq. 1) are ``A(q) = W J(q)``, ``J`` the 6 × 7
geometric Jacobian ``[v; w]`` of the tool link and

    W = [[n^T, 0], [0, e1^T], [0, e2^T]]

(no velocity across the surface, no rotation about the in-plane axes — the tool stays along
``n``): rank 3, a 4-D null space. The task policy ``b`` keeps the tool on the plane, at a small
stand-off ``d`` and pointing into it, with a proportional gain ``k`` (``d`` and ``k`` drawn per
demonstration, so the task motion differs between demonstrations):

    b = (-k (n^T (p - c) - d), k e1^T w_err, k e2^T w_err),  w_err = z_tool x (-n).

The null-space policy ``pi(q)`` is one function of ``q`` per trial: a circular wiping motion in
the plane about the trial's centre ``c_w`` (radius ``r``, speed ``s``), mapped to the joints by
the damped pseudo-inverse of the tool's linear Jacobian, plus joint centring towards the home
pose. Observations ``u = A^+ b + N pi`` (eq. 2-3), Euler roll-outs from near a home pose on the
plane (found by damped least squares).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from ._euler import as_generator
from ._record import NpzMixin

__all__ = ["Plane", "WipingData", "WipingArm", "surface_normal"]

#: a nominal configuration of the iiwa above a table in front of it (radians)
NOMINAL_Q = (0.0, 0.6, 0.0, -1.4, 0.0, 1.1, 0.0)
#: the nominal surface point in the base frame (metres)
NOMINAL_POINT = (0.55, 0.0, 0.35)


@dataclass(frozen=True)
class Plane:
    """A surface: ``point (3,)``, unit ``normal (3,)``, in-plane unit axes ``e1``, ``e2`` (with
    ``normal = e1 x e2``), and the wiping circle's ``centre (3,)`` (on the plane) and ``radius``."""

    point: Tensor
    normal: Tensor
    e1: Tensor
    e2: Tensor
    centre: Tensor
    radius: float

    @staticmethod
    def tilted(roll: float, pitch: float, point, centre_offset=(0.0, 0.0), radius: float = 0.08) -> Plane:
        """The horizontal plane rotated by ``roll`` about x then ``pitch`` about y, through
        ``point``; the circle's centre ``centre_offset`` along ``(e1, e2)`` from the point."""
        cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
        Rx = torch.tensor([[1, 0, 0], [0, cr, -sr], [0, sr, cr]], dtype=torch.float64)
        Ry = torch.tensor([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]], dtype=torch.float64)
        R = Ry @ Rx
        e1, e2, n = R[:, 0], R[:, 1], R[:, 2]
        p = torch.as_tensor(point, dtype=torch.float64)
        c = p + centre_offset[0] * e1 + centre_offset[1] * e2
        return Plane(p, n, e1, e2, c, float(radius))

    def weights(self) -> Tensor:
        """``W (3, 6)``: the rows of ``[v; w]`` that the constraint fixes."""
        z = torch.zeros(3, dtype=torch.float64)
        return torch.stack([torch.cat([self.normal, z]), torch.cat([z, self.e1]), torch.cat([z, self.e2])])

    def moved(self, offset: float, centre_offset=(0.0, 0.0), radius: float | None = None) -> Plane:
        """The same orientation (so the same constraint ``W``) shifted ``offset`` along the
        normal, with a new wiping circle ``centre_offset`` along ``(e1, e2)`` from the moved
        point (``radius``: default the same)."""
        p = self.point + offset * self.normal
        c = p + centre_offset[0] * self.e1 + centre_offset[1] * self.e2
        return Plane(p, self.normal, self.e1, self.e2, c, self.radius if radius is None else float(radius))


def surface_normal(Lam: Tensor) -> Tensor:
    """The surface normal ``(..., 3)`` (unit, sign arbitrary) that rows ``Lam (..., S, 6)`` of the
    tool twist ``[v; w]`` constrain: the linear part of the row-space direction with the least
    angular part (for the true ``W`` its first row, ``(n, 0)``). For a learnt selection ``Lam``
    (Algorithm 1) or ``A~ J^+`` (Algorithm 2), of full row rank ``S >= 1``."""
    Qr = torch.linalg.svd(Lam.transpose(-1, -2), full_matrices=False)[0]  # row-space basis (6, S)
    y = torch.linalg.svd(Qr[..., 3:, :], full_matrices=True)[2][..., -1, :]  # least angular part
    v = (Qr[..., :3, :] @ y[..., None])[..., 0]
    return v / v.norm(dim=-1, keepdim=True).clamp_min(1e-300)


def _surface_errors(p: Tensor, z: Tensor, point: Tensor, n: Tensor, standoff) -> tuple[Tensor, Tensor]:
    """The tool's height above its stand-off ``(T,)`` and its axis error ``z x (-n)`` ``(T, 3)``
    (tool positions ``p`` and axes ``z``, surface points and normals ``n``)."""
    return ((p - point) * n).sum(-1) - standoff, torch.linalg.cross(z, -n)


@dataclass
class WipingData(NpzMixin):
    """``M`` observations, trajectory-major (``n_demos`` demonstrations of ``n_steps``):
    ``X (M, 7)`` joint angles, ``U (M, 7)`` joint velocities, ``A (M, 3, 7)``, ``N (M, 7, 7)``,
    ``pi``, ``u_ns``, ``u_ts (M, 7)``, ``b (M, 3)``, ``tool (M, 3)`` tool positions, ``traj``,
    ``step (M,)``; ``q_traj (n_demos, n_steps + 1, 7)``; ``planes`` the demonstrations' surfaces
    (one per trial, or one per demonstration), ``gain``, ``standoff (n_demos,)``."""

    X: Tensor
    U: Tensor
    A: Tensor
    N: Tensor
    pi: Tensor
    u_ns: Tensor
    u_ts: Tensor
    b: Tensor
    tool: Tensor
    traj: Tensor
    step: Tensor
    q_traj: Tensor
    planes: list
    gain: Tensor
    standoff: Tensor

    def __len__(self) -> int:
        return self.X.shape[0]


class WipingArm:
    """The iiwa wiping a plane (module docstring). ``chain``: its kinematics (default: the tool
    link of :func:`torch_constraints.systems.robots.chain` ``("kuka_iiwa")``)."""

    def __init__(self, chain=None, speed: float = 0.15, radial_gain: float = 2.0, centring: float = 0.2):
        if chain is None:
            from .robots import chain as robot_chain

            chain = robot_chain("kuka_iiwa")
        self.chain = chain
        self.speed, self.radial_gain, self.centring = speed, radial_gain, centring
        self.home_nominal = torch.tensor(NOMINAL_Q, dtype=torch.float64)

    # -- kinematics
    def tool(self, q: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Tool position ``(T, 3)``, tool z-axis ``(T, 3)`` and Jacobian ``(T, 6, 7)`` at ``q``."""
        T, J = self.chain.transforms_and_jacobian(q)
        return T[:, 0, :3, 3], T[:, 0, :3, 2], J

    def constraint(self, q: Tensor, W: Tensor) -> Tensor:
        """``A = W J(q)`` ``(T, 3, 7)`` for ``W (T, 3, 6)`` (or ``(3, 6)``)."""
        return W @ self.tool(q)[2]

    def home(self, plane: Plane, iters: int = 200) -> Tensor:
        """A configuration ``(7,)`` with the tool at the plane's point, pointing into it
        (damped least squares from :data:`NOMINAL_Q`, joint centring in the null space but for
        the last 50 steps)."""
        q = self.home_nominal.clone()[None]
        target = -plane.normal
        for i in range(iters):
            p, z, J = self.tool(q)
            e = torch.cat([plane.point - p[0], torch.linalg.cross(z[0], target)])
            Jt = J[0]
            G = Jt @ Jt.T + 1e-4 * torch.eye(6, dtype=q.dtype)
            dq = Jt.T @ torch.linalg.solve(G, e)
            Nj = torch.eye(7, dtype=q.dtype) - Jt.T @ torch.linalg.solve(G, Jt)
            centre = 0.1 if i < iters - 50 else 0.0  # the last steps: the pose alone, exactly
            q = q + dq + centre * (Nj @ (self.home_nominal - q[0]))
        return q[0]

    # -- policies
    def task_policy(
        self, q: Tensor, planes: list[Plane], idx: Tensor, gain: Tensor, standoff: Tensor
    ) -> Tensor:
        """``b (T, 3)`` of trajectories ``idx`` (their planes ``planes[idx]``)."""
        p, z, _ = self.tool(q)
        n = torch.stack([planes[i].normal for i in idx.tolist()])
        c = torch.stack([planes[i].point for i in idx.tolist()])
        e1 = torch.stack([planes[i].e1 for i in idx.tolist()])
        e2 = torch.stack([planes[i].e2 for i in idx.tolist()])
        dist, w_err = _surface_errors(p, z, c, n, standoff)
        return gain[:, None] * torch.stack([-dist, (e1 * w_err).sum(-1), (e2 * w_err).sum(-1)], -1)

    def null_policy(self, q: Tensor, planes: list[Plane], idx: Tensor, home: Tensor) -> Tensor:
        """``pi (T, 7)``: the wiping circle's velocity mapped to the joints, plus centring."""
        p, _, J = self.tool(q)
        n = torch.stack([planes[i].normal for i in idx.tolist()])
        cw = torch.stack([planes[i].centre for i in idx.tolist()])
        radius = torch.tensor([planes[i].radius for i in idx.tolist()], dtype=q.dtype)
        d = p - cw
        d = d - (d * n).sum(-1, keepdim=True) * n  # in the plane
        rho = d.norm(dim=-1, keepdim=True).clamp_min(1e-9)
        radial = d / rho
        tangent = torch.linalg.cross(n, radial)
        v = self.speed * tangent + self.radial_gain * (radius[:, None] - rho) * radial
        Jv = J[:, :3]
        G = Jv @ Jv.transpose(1, 2) + 1e-4 * torch.eye(3, dtype=q.dtype)
        return (Jv.transpose(1, 2) @ torch.linalg.solve(G, v[..., None]))[..., 0] + self.centring * (home - q)

    # -- replay (torch_constraints.control)
    def task_fn(self, plane: Plane, standoff: float = 0.0):
        """``q (M, 7) -> (r (M, 6), J (M, 6, 7))`` for :mod:`torch_constraints.control` with
        target 0: ``r = ((n.(p - c) - d) n, -w_err)``, so the task error ``e = -r`` is the
        twist that :meth:`task_policy` asks for, ``W e = b / k``. Form (a) with ``Lam = W`` and
        form (b) with the true ``N`` both give ``A^+ b`` (``J J^+ = I``)."""

        def fn(q: Tensor) -> tuple[Tensor, Tensor]:
            p, z, J = self.tool(q)
            n = plane.normal.expand_as(p)
            dist, w_err = _surface_errors(p, z, plane.point, n, standoff)
            return torch.cat([dist[:, None] * n, -w_err], -1), J

        return fn

    def null_policy_fn(self, plane: Plane, home: Tensor):
        """``q (M, 7) -> pi (M, 7)``: :meth:`null_policy` for one surface and home pose."""
        return lambda q: self.null_policy(q, [plane], torch.zeros(q.shape[0], dtype=torch.long), home)

    # -- data
    def generate(
        self,
        n_demos: int = 12,
        n_steps: int = 40,
        dt: float = 0.05,
        seed: int | torch.Generator | None = 0,
        plane: Plane | None = None,
        per_demo_planes: bool = False,
        start_spread: float = 0.05,
        max_standoff: float = 0.02,
    ) -> WipingData:
        """``n_demos`` demonstrations of ``n_steps`` Euler steps of ``dt``, starting within
        ``start_spread`` rad (per joint) of the home pose on the surface. One surface for all
        (``plane``, or drawn: roll and pitch within ±30°), or with ``per_demo_planes`` one drawn
        per demonstration (its own wiping centre too). Gains in [1, 3] and stand-offs in
        [0, ``max_standoff``] m per demonstration."""
        gen = as_generator(seed)

        def u(k: int) -> Tensor:
            return torch.rand(k, generator=gen, dtype=torch.float64)

        def draw() -> Plane:
            roll, pitch = (math.radians(30) * (2 * u(2) - 1)).tolist()
            point = torch.tensor(NOMINAL_POINT, dtype=torch.float64) + 0.05 * (2 * u(3) - 1)
            off = (0.04 * (2 * u(2) - 1)).tolist()
            return Plane.tilted(roll, pitch, point, off, radius=float(0.05 + 0.05 * u(1)))

        if per_demo_planes:
            planes = [draw() for _ in range(n_demos)]
        else:
            one = plane if plane is not None else draw()
            planes = [one] * n_demos
        gain = 1.0 + 2.0 * u(n_demos)
        standoff = max_standoff * u(n_demos)
        homes = {id(p): self.home(p) for p in planes}
        home = torch.stack([homes[id(p)] for p in planes])
        q = home + start_spread * (2 * torch.rand(n_demos, 7, generator=gen, dtype=torch.float64) - 1)
        W = torch.stack([p.weights() for p in planes])  # (n_demos, 3, 6)
        idx = torch.arange(n_demos)
        qs, recs = [q], []
        for _ in range(n_steps):
            p, _, J = self.tool(q)
            A = W @ J
            b = self.task_policy(q, planes, idx, gain, standoff)
            pi = self.null_policy(q, planes, idx, home)
            Apinv = torch.linalg.pinv(A)
            Np = torch.eye(7, dtype=q.dtype) - Apinv @ A
            u_ts = (Apinv @ b[..., None])[..., 0]
            u_ns = (Np @ pi[..., None])[..., 0]
            recs.append(dict(X=q, U=u_ts + u_ns, A=A, N=Np, pi=pi, u_ns=u_ns, u_ts=u_ts, b=b, tool=p))
            q = q + dt * (u_ts + u_ns)
            qs.append(q)

        def stack(key: str) -> Tensor:  # (n_steps, T, ...) -> (T * n_steps, ...)
            x = torch.stack([r[key] for r in recs], dim=1)
            return x.reshape(n_demos * n_steps, *x.shape[2:])

        steps = torch.arange(n_steps).repeat(n_demos)
        traj = torch.arange(n_demos).repeat_interleave(n_steps)
        fields = {k: stack(k) for k in ("X", "U", "A", "N", "pi", "u_ns", "u_ts", "b", "tool")}
        return WipingData(
            **fields,
            traj=traj,
            step=steps,
            q_traj=torch.stack(qs, 1),
            planes=planes,
            gain=gain,
            standoff=standoff,
        )
