"""``to_npz``: a system's generated data as a recording that ``read_recording`` and
``torch-constraints fit`` read (``X``, ``U``, ``groups`` = the trajectories, the ground truth)."""

from __future__ import annotations

import os

__all__ = ["NpzMixin"]


class NpzMixin:
    """``to_npz(path)`` for the systems' data classes (one problem: ``X`` of shape ``(N, P)``)."""

    def to_npz(self, path: str | os.PathLike) -> None:
        """Write the data as an ``.npz`` recording, atomically: ``X``, ``U``, ``groups`` (the
        trajectory of each point, where the data has one) and ``N``, ``pi``, ``u_ns``,
        ``u_ts``, the ground truth that ``torch-constraints evaluate`` scores against."""
        from ..io import write_npz

        if self.X.ndim != 2:
            raise ValueError(
                f"to_npz writes one problem, X of shape (N, P); this data has shape {tuple(self.X.shape)}: "
                "index one trial first, e.g. data[0].to_npz(path)"
            )
        truth = {k: getattr(self, k) for k in ("N", "pi", "u_ns", "u_ts")}
        write_npz(path, self.X, self.U, getattr(self, "traj", None), **truth)
