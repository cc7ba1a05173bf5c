"""Candidate rows that a model file holds (torch_constraints.features.JacobianRows): the rows of
a URDF's Jacobian, chosen by index or name, and an Algorithm 1 model that ``tc.load`` rebuilds
without ``features=``."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

import torch_constraints as tc
from torch_constraints.systems.planar_arm import DEFAULT_URDF, PlanarArm


@pytest.fixture(scope="module")
def arm():
    return PlanarArm()


def test_rows_are_the_planar_task_jacobian(arm):
    """Default rows: the non-zero ones of the planar x-z arm, (v_x, v_z, w_y), which are the
    task Jacobian's (x, z, -psi) rows."""
    f = tc.JacobianRows(DEFAULT_URDF, "end_effector")
    assert f.row_names == ["end_effector:v_x", "end_effector:v_z", "end_effector:w_y"]
    q = torch.rand(7, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    J = arm.task(q)[1]
    Phi = f(q)
    assert Phi.shape == (7, 3, 3)
    torch.testing.assert_close(Phi[:, :2], J[:, :2])
    torch.testing.assert_close(Phi[:, 2], -J[:, 2])
    by_name = tc.JacobianRows(DEFAULT_URDF, "end_effector", rows=["v_x", "w_y"])
    assert by_name.rows == [0, 4] and torch.equal(by_name(q), Phi[:, [0, 2]])


@pytest.mark.parametrize(
    "rows, fragment",
    [(["v_q"], "unknown Jacobian row 'v_q'"), ([6], "out of range for 6 rows"), (["hand:v_x"], "unknown")],
)
def test_bad_rows_are_named(rows, fragment):
    with pytest.raises(ValueError, match=fragment):
        tc.JacobianRows(DEFAULT_URDF, "end_effector", rows=rows)


def test_algorithm_1_model_loads_without_features(arm, tmp_path):
    """The model file holds the URDF text, links, joints and rows: ``tc.load`` rebuilds the same
    candidate rows, also when the URDF file has gone; ``from_spec(urdf=)`` swaps the URDF."""
    tr = arm.generate("xz", 10, 20, seed=0)
    urdf = tmp_path / "arm.urdf"
    urdf.write_text(Path(DEFAULT_URDF).read_text())
    f = tc.JacobianRows(urdf, "end_effector")
    m = tc.learn_constraints(tr.X, tr.U, groups=tr.traj, features=f, ns_basis=9, constraint_basis=4)
    m.save(tmp_path / "m.pt")
    urdf.unlink()
    back = tc.load(tmp_path / "m.pt")
    assert isinstance(back.features, tc.JacobianRows) and back.features.row_names == f.row_names
    assert str(urdf) in back.features.source
    assert torch.equal(back.projection(tr.X), m.projection(tr.X))
    longer = tmp_path / "longer.urdf"
    longer.write_text(
        Path(DEFAULT_URDF).read_text().replace('<origin xyz="1.0 0 0"', '<origin xyz="1.3 0 0"', 1)
    )
    other = tc.JacobianRows.from_spec(back.features.spec(), urdf=longer)
    assert not torch.allclose(other(tr.X), f(tr.X))
    with pytest.raises(ValueError, match="not a urdf_jacobian"):
        tc.JacobianRows.from_spec({"kind": "x"})


def test_user_callables_still_need_features(arm, tmp_path):
    tr = arm.generate("xz", 10, 20, seed=0)
    m = tc.learn_constraints(tr.X, tr.U, groups=tr.traj, features=lambda q: arm.task(q)[1], ns_basis=9)
    m.save(tmp_path / "m.pt")
    with pytest.raises(ValueError, match="pass its features="):
        tc.load(tmp_path / "m.pt")
