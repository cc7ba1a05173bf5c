"""Candidate rows ``Phi(x)`` of Algorithm 1 that a model file can hold.

Algorithm 1 learns a selection ``Lambda`` of ``A(x) = Lambda Phi(x)`` from candidate rows
``Phi(x)``, such as the rows of a robot's Jacobian. ``features=`` takes any callable; a
:class:`JacobianRows` is the one that is also data: its description (the URDF's text, the
links, joints and rows) is stored inside the model file, so :func:`torch_constraints.load`
rebuilds it without being given ``features=`` again. Loading parses the stored URDF text
(yourdfpy, pytorch-kinematics); it runs no code from the file.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence

import torch
from torch import Tensor

from .kinematics import KinematicChain, _read_urdf_text

__all__ = ["JACOBIAN_ROWS", "JacobianRows"]

#: Rows of a link's geometric Jacobian (:meth:`KinematicChain.jacobian`), in order.
JACOBIAN_ROWS = ("v_x", "v_y", "v_z", "w_x", "w_y", "w_z")
_KIND = "urdf_jacobian"


class JacobianRows:
    """``Phi(q)``: rows of the geometric Jacobian of ``links`` of a URDF robot at ``q = x``
    (``[v; w]`` in the root frame, 6 rows per link, links stacked), for ``features=``.

    Args:
        urdf: a URDF file or its XML text (the text is stored in the model file).
        links: a link name or several.
        joints: the actuated joints that form ``q = x``, in order (default: all, in URDF order).
        rows: the Jacobian rows to keep: indices into the ``6 * len(links)`` rows, or names
            (``"v_x"`` … ``"w_z"``, ``"link:v_x"`` with several links). ``None`` keeps the rows
            that are not identically zero, judged at 8 random configurations (seed 0) within
            the joint limits (``[-pi, pi]`` where unbounded): e.g. ``v_x, v_z, w_y`` of a
            planar x-z arm.
        device: of the kinematic chain.

    Calling it maps ``X (N, P)`` (``P`` = the number of joints) to ``Phi (N, R, P)``.
    """

    def __init__(
        self,
        urdf: str | os.PathLike,
        links: str | Sequence[str],
        joints: Sequence[str] | None = None,
        rows: Sequence[int | str] | None = None,
        device: str | torch.device | None = None,
    ):
        text, self.source = _read_urdf_text(urdf)
        self.urdf_text = text
        self.links = [links] if isinstance(links, str) else list(links)
        self.chain = KinematicChain(text, self.links, joints=joints, dtype=torch.float64, device=device)
        self.joints = list(self.chain.joint_names)
        n = 6 * len(self.links)
        self.rows = self._nonzero_rows() if rows is None else [self._row_index(r, n) for r in rows]
        if not self.rows:
            raise ValueError(f"links {self.links}: the Jacobian is zero (a link that does not move?)")
        self.row_names = [f"{self.links[r // 6]}:{JACOBIAN_ROWS[r % 6]}" for r in self.rows]
        self._idx = torch.tensor(self.rows, device=self.chain.device)

    def _row_index(self, r: int | str, n: int) -> int:
        if isinstance(r, str):
            link, _, name = r.rpartition(":")
            if (
                name not in JACOBIAN_ROWS
                or (link and link not in self.links)
                or (not link and len(self.links) > 1)
            ):
                raise ValueError(
                    f"unknown Jacobian row {r!r}: one of {', '.join(JACOBIAN_ROWS)}"
                    + (f", as 'link:row' with links {self.links}" if len(self.links) > 1 else "")
                )
            return 6 * (self.links.index(link) if link else 0) + JACOBIAN_ROWS.index(name)
        if isinstance(r, bool) or not isinstance(r, int) or not 0 <= r < n:
            raise ValueError(f"Jacobian row {r!r} out of range for {n} rows")
        return int(r)

    def _nonzero_rows(self) -> list[int]:
        lim = self.chain.limits.cpu()
        lo = torch.where(torch.isfinite(lim[:, 0]), lim[:, 0], torch.full_like(lim[:, 0], -math.pi))
        hi = torch.where(torch.isfinite(lim[:, 1]), lim[:, 1], torch.full_like(lim[:, 1], math.pi))
        gen = torch.Generator().manual_seed(0)
        q = lo + (hi - lo) * torch.rand(8, self.chain.n_joints, generator=gen, dtype=torch.float64)
        size = self.chain.jacobian(q).abs().amax(dim=(0, 2)).cpu()  # (6L,)
        return [i for i in range(size.numel()) if size[i] > 1e-12 * max(1.0, float(size.max()))]

    def __call__(self, X: Tensor) -> Tensor:
        return self.chain.jacobian(X)[:, self._idx]

    def __repr__(self) -> str:
        return f"JacobianRows({self.source}, links={self.links}, rows={self.row_names})"

    def spec(self) -> dict:
        """The JSON-able description that :meth:`from_spec` rebuilds it from (the URDF text
        included: the model file does not depend on the URDF file staying where it was)."""
        return {
            "kind": _KIND,
            "urdf_text": self.urdf_text,
            "source": self.source,
            "links": self.links,
            "joints": self.joints,
            "rows": self.rows,
            "row_names": self.row_names,
        }

    @classmethod
    def from_spec(cls, spec: dict, device=None, urdf: str | os.PathLike | None = None) -> JacobianRows:
        """Rebuild from :meth:`spec` (``urdf``: another URDF file or text instead of the stored
        one, e.g. a corrected description with the same joints)."""
        if not isinstance(spec, dict) or spec.get("kind") != _KIND:
            raise ValueError(f"not a {_KIND} feature description")
        rows = spec["rows"]
        if not isinstance(rows, list) or not all(type(r) is int for r in rows):
            raise ValueError("its Jacobian rows must be a list of ints")
        text = urdf if urdf is not None else spec["urdf_text"]
        out = cls(text, spec["links"], spec["joints"], rows, device)
        if urdf is None and isinstance(spec.get("source"), str):
            out.source = spec["source"]  # where the stored text came from
        return out
