"""Simulated systems (toy, planar arm, AR10 hand) and the URDFs shipped with the package."""

from torch_constraints.systems._urdf import urdf_names, urdf_path

__all__ = ["urdf_names", "urdf_path"]
