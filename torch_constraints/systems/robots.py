"""Robot descriptions written by others: the KUKA LBR iiwa and the Franka Panda that the
``pybullet`` package ships in ``pybullet_data/`` (mesh references, inertials and all), read from
the installed package — never copied into this project — through the library's URDF path
(yourdfpy + pytorch-kinematics, :class:`~torch_constraints.kinematics.KinematicChain`).

An optional extra: ``pip install -e ".[robots]"`` (the test command installs it).

Example:
    >>> from torch_constraints.systems import robots
    >>> chain = robots.chain("kuka_iiwa")  # doctest: +SKIP
    >>> chain.jacobian(torch.zeros(1, 7)).shape  # doctest: +SKIP
    torch.Size([1, 6, 7])
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch

from ..kinematics import KinematicChain

__all__ = ["ROBOTS", "Robot", "data_dir", "urdf_file", "chain"]


@dataclass(frozen=True)
class Robot:
    """A description in ``pybullet_data``: its file, the link whose pose is the tool's and the
    joints that form ``q`` (the arm's, without gripper fingers)."""

    file: str
    tool_link: str
    joints: tuple[str, ...]


ROBOTS = {
    "kuka_iiwa": Robot(
        "kuka_iiwa/model.urdf", "lbr_iiwa_link_7", tuple(f"lbr_iiwa_joint_{i}" for i in range(1, 8))
    ),
    "franka_panda": Robot(
        "franka_panda/panda.urdf", "panda_hand", tuple(f"panda_joint{i}" for i in range(1, 8))
    ),
}


def data_dir() -> Path:
    """The installed ``pybullet_data`` folder; ``ModuleNotFoundError`` saying how to install it."""
    try:
        import pybullet_data
    except ImportError:
        raise ModuleNotFoundError(
            'the robot descriptions come with the pybullet package: pip install -e ".[robots]" '
            "(or pip install pybullet)"
        ) from None
    return Path(pybullet_data.getDataPath())


def urdf_file(name: str) -> Path:
    """The URDF of robot ``name`` (a key of :data:`ROBOTS`) inside the installed package."""
    if name not in ROBOTS:
        raise ValueError(f"unknown robot {name!r}; known: {', '.join(ROBOTS)}")
    path = data_dir() / ROBOTS[name].file
    if not path.is_file():
        raise FileNotFoundError(f"{path} is missing from the installed pybullet_data")
    return path


def chain(
    name: str,
    end_links: str | list[str] | None = None,
    dtype: torch.dtype = torch.float64,
    device: torch.device | str | None = None,
) -> KinematicChain:
    """The batched FK and geometric Jacobians of robot ``name``'s ``end_links`` (default: its
    tool link) in the joints of :data:`ROBOTS` (other actuated joints, e.g. fingers, held at 0)."""
    robot = ROBOTS[name] if name in ROBOTS else None
    path = urdf_file(name)
    links = robot.tool_link if end_links is None else end_links
    return KinematicChain(path, links, joints=list(robot.joints), dtype=dtype, device=device)
