"""Batched forward kinematics and Jacobians of URDF robots.

:class:`KinematicChain` parses and validates a URDF with ``yourdfpy`` and evaluates it
with ``pytorch-kinematics``, fixing three discrepancies of pytorch-kinematics 0.10 with
the URDF model that ``yourdfpy`` (and the URDF specification) describe:

* **Precision.** pytorch-kinematics builds the joint origins in float32 even for a
  float64 chain (errors at float32 resolution for origins that float32 cannot represent). The
  origins and axes are replaced by yourdfpy's float64 values, so FK agrees with yourdfpy to
  float64 rounding (design notes, "Float64 joint origins").
* **Mimic joints.** pytorch-kinematics treats ``<mimic>`` joints as extra free joints.
  Here ``q_mimic = multiplier * q_master + offset`` is applied in FK, and the Jacobian
  gets the chain rule (the mimic column, times the multiplier, is added to the master).
* **Default axis.** A joint without ``<axis>`` rotates about z in pytorch-kinematics, but
  about x under the URDF specification and yourdfpy; yourdfpy's axis is used.

Joint axes are normalised (as pytorch-kinematics and KDL do). yourdfpy's own FK does not
normalise *prismatic* axes, so it disagrees with this module for non-unit prismatic axes.

Conventions: all results are expressed in the frame of the URDF's root link; a link's
pose is that of its frame (the child frame of the joint that ends in it). Jacobians are
geometric: ``[v; w] = J qdot`` with ``v`` the linear velocity of the link-frame origin and
``w`` the angular velocity, both in the root frame.

Planar task coordinates (for arms moving in the root's x-z plane, like
``urdf/planar_3link.urdf``): ``r = (x, z, psi)``, where ``psi`` is the angle of the end
link's x axis in the x-z plane, measured from +x toward +z (a right-handed rotation about
-y). For the planar three-link arm ``psi = q1 + q2 + q3``. ``psi`` is returned unwrapped
(affine in ``q``), not folded into (-pi, pi].
"""

from __future__ import annotations

import io
import math
import os
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import pytorch_kinematics as pk
import torch
import yourdfpy

__all__ = ["KinematicChain", "planar_task"]

# Joint types that pytorch-kinematics can evaluate (it has no floating/planar joints).
_SUPPORTED_JOINT_TYPES = ("revolute", "continuous", "prismatic", "fixed")


def _read_urdf_text(urdf: str | os.PathLike) -> tuple[str, str]:
    """Return ``(xml_text, description)`` for a URDF path or XML string."""
    if isinstance(urdf, str) and urdf.lstrip().startswith("<"):
        return urdf, "URDF string"
    if not isinstance(urdf, (str, os.PathLike)):
        raise TypeError(f"urdf must be a path or an XML string, got {type(urdf).__name__}")
    path = Path(urdf)
    if not path.is_file():
        raise ValueError(f"URDF file not found: {path}")
    return path.read_text(), f"URDF file {path}"


def _load_urdf(text: str, what: str) -> yourdfpy.URDF:
    """Parse strictly, validate with yourdfpy and check the kinematic tree.

    yourdfpy silently falls back to a *recovering* XML parser, so the document is first
    parsed strictly with the standard library to report malformed XML as such.
    """
    try:
        root = ET.fromstring(text)
    except ET.ParseError as e:
        raise ValueError(f"malformed URDF ({what}): invalid XML: {e}") from e
    if root.tag != "robot":
        raise ValueError(f"malformed URDF ({what}): root element is <{root.tag}>, not <robot>")
    for tag in ("link", "joint"):
        for el in root.findall(tag):
            if not el.get("name"):
                raise ValueError(f"malformed URDF ({what}): a <{tag}> has no name")
    for el in root.findall("joint"):
        for sub in ("parent", "child"):
            s = el.find(sub)
            if s is None or not s.get("link"):
                raise ValueError(f"malformed URDF ({what}): joint '{el.get('name')}' lacks <{sub} link=...>")
    try:
        model = yourdfpy.URDF.load(io.BytesIO(text.encode()), build_scene_graph=False, load_meshes=False)
    except Exception as e:  # yourdfpy raises assorted errors (AttributeError, KeyError...)
        raise ValueError(f"malformed URDF ({what}): yourdfpy could not parse it: {e}") from e
    if not model.validate():
        msgs = "; ".join(str(err) for err in model.errors)
        raise ValueError(f"invalid URDF ({what}): {msgs}")

    robot = model.robot
    link_names = [lk.name for lk in robot.links]
    joint_names = [j.name for j in robot.joints]
    for kind, names in (("link", link_names), ("joint", joint_names)):
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"invalid URDF ({what}): duplicate {kind} names {dup}")
    if not robot.joints:
        raise ValueError(f"invalid URDF ({what}): it has no joints")
    parent_of: dict[str, str] = {}
    for j in robot.joints:
        for end in (j.parent, j.child):
            if end not in link_names:
                raise ValueError(f"invalid URDF ({what}): joint '{j.name}' refers to unknown link '{end}'")
        if j.child in parent_of:
            raise ValueError(f"invalid URDF ({what}): link '{j.child}' is the child of several joints")
        parent_of[j.child] = j.parent
        if j.type not in _SUPPORTED_JOINT_TYPES:
            raise ValueError(
                f"unsupported URDF ({what}): joint '{j.name}' has type '{j.type}'; "
                f"supported types are {_SUPPORTED_JOINT_TYPES}"
            )
        if j.type != "fixed" and not np.linalg.norm(j.axis) > 0:
            raise ValueError(f"invalid URDF ({what}): joint '{j.name}' has a zero axis")
    roots = [n for n in link_names if n not in parent_of]
    if len(roots) != 1:
        raise ValueError(f"invalid URDF ({what}): the links must form one tree, found roots {roots}")
    # Every link must hang below the root (this also excludes cycles).
    children: dict[str, list[str]] = {}
    for c, p in parent_of.items():
        children.setdefault(p, []).append(c)
    seen, stack = set(), [roots[0]]
    while stack:
        n = stack.pop()
        seen.add(n)
        stack.extend(children.get(n, []))
    if len(seen) != len(link_names):
        raise ValueError(
            f"invalid URDF ({what}): links {sorted(set(link_names) - seen)} are not "
            f"connected to the root '{roots[0]}' (disconnected or cyclic)"
        )
    actuated = set(model.actuated_joint_names)
    for j in robot.joints:
        if j.mimic is not None and j.mimic.joint not in actuated:
            raise ValueError(
                f"unsupported URDF ({what}): joint '{j.name}' mimics '{j.mimic.joint}', "
                "which is not an actuated (non-fixed, non-mimic) joint"
            )
    # The scene graph is what yourdfpy's own FK (update_cfg/get_transform) uses.
    return yourdfpy.URDF(robot=robot, build_scene_graph=True, load_meshes=False)


def _build_pk_chain(text: str, model: yourdfpy.URDF, dtype: torch.dtype, device: torch.device) -> pk.Chain:
    """Build a pytorch-kinematics chain whose offsets and axes are yourdfpy's float64 ones."""
    from pytorch_kinematics.urdf_parser_py.xml_reflection import core

    # pk's own parser writes a line to stderr per tag it does not model (e.g. pybullet's
    # <contact>); yourdfpy has validated the file, and only the kinematics is read here
    report, core.on_error = core.on_error, lambda message: None
    try:
        chain = pk.build_chain_from_urdf(text)
    except Exception as e:
        raise ValueError(f"pytorch-kinematics could not build a chain from the URDF: {e}") from e
    finally:
        core.on_error = report
    root = chain.find_frame(model.base_link)
    if root is None:
        raise ValueError(f"pytorch-kinematics chain has no root frame '{model.base_link}'")
    root.link.offset = None
    root.joint.offset = None
    for j in model.robot.joints:
        frame = chain.find_frame(j.child)  # pytorch-kinematics names frames after child links
        if frame is None or frame.joint.name != j.name:
            raise ValueError(f"pytorch-kinematics chain lacks joint '{j.name}'")
        origin = np.eye(4) if j.origin is None else np.asarray(j.origin, dtype=np.float64)
        frame.joint.offset = pk.Transform3d(matrix=torch.tensor(origin, dtype=torch.float64))
        if j.type != "fixed":  # axes are directions: normalised, as in KDL and pk
            axis = np.asarray(j.axis, dtype=np.float64)
            frame.joint.axis = torch.tensor(axis / np.linalg.norm(axis), dtype=torch.float64)
        frame.link.offset = None  # URDF links carry no frame offset
    # Re-run the Chain constructor so its precomputed (stacked) offsets use the new values.
    return pk.Chain(root, dtype=torch.float64).to(dtype=dtype, device=device)


class KinematicChain:
    """Batched FK and Jacobians of one or more links of a URDF robot.

    Args:
        urdf: path to a URDF file, or the URDF XML itself (a string starting with ``<``).
        end_links: a link name or a list of link names whose poses/Jacobians are computed.
        joints: the actuated joints that form ``q``, in this order. Default: all actuated
            joints (revolute, continuous, prismatic; not fixed, not mimic) in URDF
            document order (``yourdfpy.URDF.actuated_joint_names``).
        q_fixed: values of actuated joints *not* in ``joints`` (default 0 for each).
        dtype, device: of the chain and of every result; inputs are converted.

    Mimic joints follow their master (``multiplier * q_master + offset``), also when the
    master is held fixed.

    Raises:
        ValueError: malformed/invalid URDF, unsupported joint types, unknown links/joints.
    """

    def __init__(
        self,
        urdf: str | os.PathLike,
        end_links: str | Sequence[str],
        joints: Sequence[str] | None = None,
        q_fixed: Mapping[str, float] | None = None,
        dtype: torch.dtype = torch.float64,
        device: torch.device | str | None = None,
    ):
        text, what = _read_urdf_text(urdf)
        self.urdf = _load_urdf(text, what)  # yourdfpy model, usable as an FK reference
        self.dtype = dtype
        self.device = torch.device("cpu") if device is None else torch.device(device)

        links = [end_links] if isinstance(end_links, str) else list(end_links)
        if not links:
            raise ValueError("end_links must name at least one link")
        known = list(self.urdf.link_map)
        for name in links:
            if name not in self.urdf.link_map:
                raise ValueError(f"unknown link '{name}' in {what}; links are {known}")
        self.end_links: list[str] = links
        self.base_link: str = self.urdf.base_link

        actuated = list(self.urdf.actuated_joint_names)
        mimic = {j.name: j.mimic for j in self.urdf.robot.joints if j.mimic is not None}
        if joints is None:
            joints = actuated
        joints = list(joints)
        for name in joints:
            if name in mimic:
                raise ValueError(
                    f"joint '{name}' is a mimic joint of '{mimic[name].joint}'; select the master"
                )
            if name not in actuated:
                raise ValueError(f"'{name}' is not an actuated joint; actuated joints: {actuated}")
        if len(set(joints)) != len(joints):
            raise ValueError(f"duplicate names in joints={joints}")
        q_fixed = dict(q_fixed or {})
        for name in q_fixed:
            if name not in actuated or name in joints:
                raise ValueError(f"q_fixed names '{name}', which is not an actuated joint outside `joints`")
        self._joint_names = joints

        self._pk = _build_pk_chain(text, self.urdf, dtype, self.device)
        pk_names = self._pk.get_joint_parameter_names()

        # q_pk = q @ M^T + c maps our D joints to pytorch-kinematics' P joints (which include
        # mimic joints); the Jacobian w.r.t. q is then J_pk @ M (chain rule).
        D, P = len(joints), len(pk_names)
        M = torch.zeros(P, D, dtype=torch.float64)
        c = torch.zeros(P, dtype=torch.float64)
        for k, name in enumerate(pk_names):
            if name in mimic:
                mult, off = mimic[name].multiplier, mimic[name].offset
                master = mimic[name].joint
                if master in joints:
                    M[k, joints.index(master)] = mult
                    c[k] = off
                else:
                    c[k] = mult * q_fixed.get(master, 0.0) + off
            elif name in joints:
                M[k, joints.index(name)] = 1.0
            else:
                c[k] = q_fixed.get(name, 0.0)
        self._M = M.to(dtype=dtype, device=self.device)
        self._c = c.to(dtype=dtype, device=self.device)
        self._pk_names = pk_names

        self._frame_idx = [self._pk.frame_to_idx[name] for name in links]
        # One serial sub-chain per end link for pytorch-kinematics' geometric Jacobian;
        # its joints are scattered back into the P pytorch-kinematics joints by name.
        self._serial: list[tuple[pk.SerialChain, torch.Tensor] | None] = []
        for name in links:
            if name == self.base_link:
                self._serial.append(None)  # the root does not move: zero Jacobian
                continue
            sc = pk.SerialChain(self._pk, name, dtype=dtype, device=self.device)
            idx = [pk_names.index(n) for n in sc.get_joint_parameter_names()]
            self._serial.append((sc, torch.tensor(idx, dtype=torch.long, device=self.device)))

        lim = []
        for name in joints:
            j = self.urdf.joint_map[name]
            lo = hi = None
            if j.type != "continuous" and j.limit is not None:
                lo, hi = j.limit.lower, j.limit.upper
            lim.append([-math.inf if lo is None else lo, math.inf if hi is None else hi])
        self._limits = torch.tensor(lim, dtype=dtype, device=self.device).reshape(D, 2)
        self._planar_cache: dict[str, tuple[torch.Tensor, torch.Tensor]] = {}

    # ------------------------------------------------------------------ properties
    @property
    def joint_names(self) -> list[str]:
        """Names of the joints forming ``q`` (length ``D``), in order."""
        return list(self._joint_names)

    @property
    def n_joints(self) -> int:
        """``D``, the number of joints in ``q``."""
        return len(self._joint_names)

    @property
    def limits(self) -> torch.Tensor:
        """(D, 2) lower/upper joint limits; ``±inf`` where none (e.g. continuous joints)."""
        return self._limits.clone()

    @property
    def coupling(self) -> tuple[torch.Tensor, torch.Tensor, list[str]]:
        """``(M, c, names)``: pytorch-kinematics joints ``names`` take ``q @ M.T + c``."""
        return self._M.clone(), self._c.clone(), list(self._pk_names)

    # ------------------------------------------------------------------ helpers
    def as_batch(self, q) -> torch.Tensor:
        """(D,) or (N, D) -> (N, D) tensor of the chain's dtype/device."""
        q = torch.as_tensor(q, dtype=self.dtype, device=self.device)
        if q.ndim == 1:
            q = q.unsqueeze(0)
        if q.ndim != 2 or q.shape[1] != self.n_joints:
            raise ValueError(
                f"q must have shape (N, {self.n_joints}) or ({self.n_joints},), got {tuple(q.shape)}"
            )
        return q

    def _pk_q(self, q: torch.Tensor) -> torch.Tensor:
        return q @ self._M.T + self._c

    def actuated_configuration(self, q) -> np.ndarray:
        """(N, A) float64 numpy values of *all* actuated joints (URDF order), i.e. the
        configuration to pass to ``self.urdf.update_cfg`` for a yourdfpy reference FK."""
        q = self.as_batch(q)
        qp = self._pk_q(q).detach().cpu().double().numpy()
        idx = [self._pk_names.index(n) for n in self.urdf.actuated_joint_names]
        return qp[:, idx]

    # ------------------------------------------------------------------ kinematics
    def transforms(self, q) -> torch.Tensor:
        """(N, L, 4, 4) poses of the ``L`` end links in the root frame, for ``q`` (N, D)."""
        q = self.as_batch(q)
        T = self._pk.forward_kinematics_tensor(self._pk_q(q))  # (frames, N, 4, 4)
        return T[self._frame_idx].transpose(0, 1)

    def forward(self, q) -> dict[str, torch.Tensor]:
        """``{link: (N, 4, 4) pose in the root frame}`` for each end link."""
        T = self.transforms(q)
        return {name: T[:, i] for i, name in enumerate(self.end_links)}

    def position(self, q) -> torch.Tensor:
        """(N, 3L) positions of the end links, ``[x1, y1, z1, x2, ...]``."""
        T = self.transforms(q)
        return T[..., :3, 3].reshape(T.shape[0], -1)

    def transforms_and_jacobian(self, q) -> tuple[torch.Tensor, torch.Tensor]:
        """``(T, J)``: (N, L, 4, 4) end-link poses and (N, 6L, D) Jacobians (see
        :meth:`transforms`, :meth:`jacobian`) from one FK pass per end link."""
        q = self.as_batch(q)
        qp = self._pk_q(q)
        N, P = q.shape[0], len(self._pk_names)
        poses, blocks = [], []
        for entry in self._serial:
            Jp = torch.zeros(N, 6, P, dtype=self.dtype, device=self.device)
            if entry is None:
                T = torch.eye(4, dtype=self.dtype, device=self.device).expand(N, 4, 4)
            else:
                sc, idx = entry
                Jp[:, :, idx], T = sc.jacobian_tensor(qp[:, idx], ret_eef_pose=True)
            poses.append(T)
            blocks.append(Jp)
        return torch.stack(poses, dim=1), torch.cat(blocks, dim=1) @ self._M

    def jacobian(self, q) -> torch.Tensor:
        """(N, 6L, D) geometric Jacobians w.r.t. ``q``: per end link the rows are
        ``[v_x, v_y, v_z, w_x, w_y, w_z]`` (root frame), links stacked in order."""
        return self.transforms_and_jacobian(q)[1]

    def position_jacobian(self, q) -> torch.Tensor:
        """(N, 3L, D) linear-velocity rows of :meth:`jacobian` (d position / dq)."""
        J = self.jacobian(q)
        N, L = J.shape[0], len(self.end_links)
        return J.reshape(N, L, 6, -1)[:, :, :3].reshape(N, 3 * L, -1)

    # ------------------------------------------------------------------ planar task
    def _planar(self, end_link: str | None) -> tuple[int, torch.Tensor, torch.Tensor]:
        """Index of the link, and ``(psi0, w)`` with ``psi(q) = psi0 + w . q``.

        The chain is planar in x-z iff at q = 0 every joint moving the link rotates about
        ±y (prismatic joints are unrestricted here) and the link's y axis is ±y; rotations
        about y keep this true for every q, so psi is affine in q with slope ``-J_wy``.
        """
        name = self.end_links[0] if end_link is None else end_link
        if name not in self.end_links:
            raise ValueError(f"'{name}' is not one of end_links {self.end_links}")
        i = self.end_links.index(name)
        if name not in self._planar_cache:
            q0 = torch.zeros(1, self.n_joints, dtype=self.dtype, device=self.device)
            R = self.transforms(q0)[0, i, :3, :3]
            Jw = self.jacobian(q0)[0, 6 * i + 3 : 6 * i + 6]  # (3, D) angular rows
            tol = 1e-9 if self.dtype == torch.float64 else 1e-5
            off_plane = Jw[[0, 2]].abs().max().item() if self.n_joints else 0.0
            if off_plane > tol or abs(abs(R[1, 1].item()) - 1.0) > tol:
                raise ValueError(
                    f"link '{name}' does not move in the x-z plane (joint axes or the link's "
                    "y axis are not parallel to the root's y axis at q = 0)"
                )
            psi0 = torch.atan2(R[2, 0], R[0, 0])
            self._planar_cache[name] = (psi0, -Jw[1])
        psi0, w = self._planar_cache[name]
        return i, psi0, w

    def planar_task(self, q, end_link: str | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """``(r, J)``: planar task coordinates (N, 3) = ``(x, z, psi)`` of ``end_link``
        (default: the first end link) and their Jacobian (N, 3, D), from one FK pass.

        ``psi`` is measured from +x toward +z and unwrapped (``q1+q2+q3`` for the arm);
        the Jacobian rows are rows ``v_x``, ``v_z`` and ``-w_y`` of :meth:`jacobian`
        (minus because psi turns about -y).
        """
        q = self.as_batch(q)
        i, psi0, w = self._planar(end_link)
        T, J = self.transforms_and_jacobian(q)
        p, J = T[:, i, :3, 3], J[:, 6 * i : 6 * i + 6]
        r = torch.stack([p[:, 0], p[:, 2], psi0 + q @ w], dim=1)
        return r, torch.stack([J[:, 0], J[:, 2], -J[:, 4]], dim=1)

    def planar_pose(self, q, end_link: str | None = None) -> torch.Tensor:
        """(N, 3) planar task coordinates ``(x, z, psi)`` (see :meth:`planar_task`)."""
        q = self.as_batch(q)
        i, psi0, w = self._planar(end_link)
        p = self.transforms(q)[:, i, :3, 3]
        return torch.stack([p[:, 0], p[:, 2], psi0 + q @ w], dim=1)

    def planar_jacobian(self, q, end_link: str | None = None) -> torch.Tensor:
        """(N, 3, D) task Jacobian with rows ``(x, z, psi)`` (see :meth:`planar_task`)."""
        i, _, _ = self._planar(end_link)
        J = self.jacobian(q)[:, 6 * i : 6 * i + 6]
        return torch.stack([J[:, 0], J[:, 2], -J[:, 4]], dim=1)


def planar_task(chain: KinematicChain, q, end_link: str | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """``(r, J)``: planar task coordinates (N, 3) = (x, z, psi) and their Jacobian (N, 3, D).

    Same as :meth:`KinematicChain.planar_task`.
    """
    return chain.planar_task(q, end_link)
