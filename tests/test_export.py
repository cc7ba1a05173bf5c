"""``model.export``: a learnt model as a program that another Python (or C++) runs without this
package — ``torch.export`` files and AOTInductor packages — whose outputs are the model's."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import textwrap

import pytest
import torch

import torch_constraints as tc
from torch_constraints.export import output_names
from torch_constraints.systems import planar_arm, toy

# Reads a file written by model.export with torch alone and prints its outputs' values.
RUNNER = textwrap.dedent(
    """
    import json, sys, torch
    path, kind, x = sys.argv[1], sys.argv[2], torch.tensor(json.loads(sys.argv[3]), dtype=torch.float64)
    if kind == "program":
        extra = {"torch_constraints.json": ""}
        f = torch.export.load(path, extra_files=extra).module()
        meta = extra["torch_constraints.json"]
    else:
        f = torch._inductor.aoti_load_package(path)
        meta = f.get_metadata()["torch_constraints.json"]
    out = f(x)
    assert "torch_constraints" not in sys.modules, "the program imported torch_constraints"
    print(json.dumps({"meta": json.loads(meta), "out": [o.tolist() for o in out]}))
    """
)


def run_elsewhere(path, kind: str, x: torch.Tensor) -> tuple[dict, list[torch.Tensor]]:
    """Outputs of the exported file at ``x`` from a fresh interpreter that imports only torch
    (run outside the checkout, so the package could not even be found from the folder)."""
    p = subprocess.run(
        [sys.executable, "-c", RUNNER, str(path), kind, json.dumps(x.tolist())],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=path.parent,
    )
    assert p.returncode == 0, p.stderr[-3000:]
    res = json.loads(p.stdout.strip().splitlines()[-1])
    return res["meta"], [torch.tensor(o, dtype=torch.float64) for o in res["out"]]


def reference(model, X) -> list[torch.Tensor]:
    out = [model.projection(X), model.constraint(X)]
    if model.null_space_model is not None:
        out.append(model.null_space_component(X))
    if model.policy_model is not None:
        out.append(model.policy(X))
    return out


def assert_outputs_equal(got, want, tol: float = 1e-12):
    assert len(got) == len(want)
    for g, w in zip(got, want, strict=True):
        assert g.shape == w.shape
        if w.numel():  # a rank-0 model's A~ has no entries
            assert float((g - w).abs().max()) <= tol * max(1.0, float(w.abs().max()))


@pytest.fixture(scope="module")
def toy_model():
    d = toy.generate("linear", 150, seed=1)[0]
    return tc.learn_constraints(d.X, d.U, policy="rbf"), d


@pytest.fixture(scope="module")
def arm_model():
    arm = planar_arm.PlanarArm()
    d = arm.generate("xz", n_traj=6, n_steps=30, seed=0)
    f = tc.JacobianRows(planar_arm.DEFAULT_URDF, "end_effector")
    return tc.learn_constraints(d.X, d.U, features=f, groups=d.traj), d


@pytest.mark.parametrize("which", ["toy_model", "arm_model"])
def test_exported_program_runs_without_the_package(which, request, tmp_path):
    """Algorithm 2 with a learnt policy, and Algorithm 1 with the URDF Jacobian as candidate
    rows: the ``torch.export`` file gives the model's N~, A~, u~_ns (, pi~) for one state and
    for a batch, in a Python that never imports torch_constraints."""
    model, d = request.getfixturevalue(which)
    path = model.export(tmp_path / "m.pt2")
    for X in (d.X[:1], d.X[3:10]):
        meta, out = run_elsewhere(path, "program", X)
        assert_outputs_equal(out, reference(model, X))
    assert meta["outputs"] == output_names(model)
    assert meta["rank"] == model.rank and meta["state_dim"] == model.state_dim
    assert meta["algorithm"] == model.algorithm
    names = ["N", "A", "u_ns", "pi"] if which == "toy_model" else ["N", "A", "u_ns"]
    assert meta["outputs"] == names


def test_exported_program_checks_its_input(toy_model, tmp_path):
    model, d = toy_model
    f = torch.export.load(model.export(tmp_path / "m.pt2")).module()
    with pytest.raises(Exception, match="3|shape|size"):
        f(torch.zeros(1, 3, dtype=torch.float64))  # P = 3 for a P = 2 model


@pytest.mark.skipif(
    not (shutil.which("c++") or shutil.which("g++")), reason="AOTInductor needs a C++ compiler"
)
def test_compiled_package_gives_the_models_outputs(toy_model, tmp_path):
    model, d = toy_model
    path = model.export(tmp_path / "m_aoti.pt2", compiled=True)
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")], "temporary file left"
    meta, out = run_elsewhere(path, "compiled", d.X[:5])
    assert meta["outputs"] == output_names(model)
    assert_outputs_equal(out, reference(model, d.X[:5]))


def test_export_refuses_what_it_cannot_write(toy_model, tmp_path):
    model, d = toy_model
    batch = tc.learn_constraints(torch.stack([d.X, d.X]), torch.stack([d.U, d.U]))
    with pytest.raises(ValueError, match=r"B=2: export model\[b\]"):
        batch.export(tmp_path / "b.pt2")
    with pytest.raises(ValueError, match="is a folder"):
        model.export(tmp_path)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        model.export(tmp_path / "missing" / "m.pt2")
    # one problem of a batch exports
    path = batch[1].export(tmp_path / "b1.pt2")
    out = torch.export.load(path).module()(d.X[:2])
    assert_outputs_equal(list(out), reference(batch[1], d.X[:2]))


def test_export_of_a_user_callable_that_cannot_be_traced_says_so(tmp_path):
    import numpy as np

    d = toy.generate("linear", 80, seed=2)[0]

    def rows(X):  # numpy inside: not traceable
        return torch.as_tensor(np.repeat(np.eye(2)[None], len(X), 0))

    model = tc.learn_constraints(d.X, d.U, features=rows)
    with pytest.raises(RuntimeError, match="could not trace this model .*features="):
        model.export(tmp_path / "m.pt2")
    assert not (tmp_path / "m.pt2").exists()
