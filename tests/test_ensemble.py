"""Seed ensembles (torch_constraints.ensemble): the nearest projector to the members' mean."""

import json
import math
import os
from pathlib import Path

import pytest
import torch

import torch_constraints as tc
from torch_constraints import control
from torch_constraints.ensemble import ConstraintEnsemble, learn_ensemble
from torch_constraints.systems import toy


def _linear(theta: float, seed: int = 0):
    d = toy.generate("linear", 150, seed=seed, theta=torch.tensor([theta], dtype=torch.float64))
    return d[0]


@pytest.fixture(scope="module")
def two_constant_models():
    """Models of two constant constraints 0.3 rad apart (linear toy: learnt exactly)."""
    return [tc.learn_constraints(_linear(t).X, _linear(t).U) for t in (0.9, 1.2)]


def _null_dir(N):
    return torch.linalg.eigh(N).eigenvectors[..., -1]


def test_ensemble_of_one_model_is_the_model(two_constant_models):
    m = two_constant_models[0]
    X = 2 * torch.rand(20, 2, dtype=torch.float64) - 1
    ens = ConstraintEnsemble([m, m, m])
    assert ens.rank == m.rank == 1 and len(ens.used) == 3
    torch.testing.assert_close(ens.projection(X), m.projection(X), rtol=0, atol=1e-12)
    assert ens.spread(X).abs().max() < 1e-7
    torch.testing.assert_close(ens.null_space_component(X), m.null_space_component(X))


def test_ensemble_null_direction_is_the_bisector(two_constant_models):
    # mean of n1 n1^T and n2 n2^T has leading eigenvector (n1 + n2) / |n1 + n2| (n1 . n2 > 0)
    X = 2 * torch.rand(10, 2, dtype=torch.float64) - 1
    n1, n2 = (_null_dir(m.projection(X)) for m in two_constant_models)
    n2 = n2 * torch.sign((n1 * n2).sum(-1, keepdim=True))
    angle = torch.arccos((n1 * n2).sum(-1).clamp(max=1))
    torch.testing.assert_close(angle, torch.full_like(angle, 0.3), rtol=0, atol=1e-6)
    ens = ConstraintEnsemble(two_constant_models)
    bis = (n1 + n2) / (n1 + n2).norm(dim=-1, keepdim=True)
    torch.testing.assert_close(ens.projection(X), bis[:, :, None] * bis[:, None, :], rtol=0, atol=1e-12)
    # each member is 0.15 rad from the ensemble: spread = |N_k - N|_F / sqrt 2 = sin(0.15)
    torch.testing.assert_close(ens.spread(X), torch.full((10,), math.sin(0.15), dtype=torch.float64))


def test_ensemble_projection_and_rows_are_consistent():
    d = toy.generate("limit_cycle", 150, seed=3, constraint="state_dependent")[0]
    ens = learn_ensemble(d.X, d.U, members=3, ns_basis=16, constraint_basis=16)
    assert [m.train_info is not None for m in ens.members] == [True] * 3
    X = 2 * torch.rand(50, 2, dtype=torch.float64) - 1
    N = ens.projection(X)
    torch.testing.assert_close(N, N.transpose(-1, -2), rtol=0, atol=1e-12)
    torch.testing.assert_close(N @ N, N, rtol=0, atol=1e-12)
    tr = N.diagonal(dim1=-2, dim2=-1).sum(-1)
    torch.testing.assert_close(tr, torch.full_like(tr, 2.0 - ens.rank))
    A = ens.constraint(X)
    assert A.shape == (50, ens.rank, 2)
    torch.testing.assert_close(A @ A.transpose(-1, -2), torch.eye(ens.rank, dtype=A.dtype).expand(50, -1, -1))
    torch.testing.assert_close(torch.eye(2, dtype=A.dtype) - A.transpose(-1, -2) @ A, N, rtol=0, atol=1e-12)
    # the replay helpers take it as a model (form b)
    fn = control.as_projection_fn(ens)
    torch.testing.assert_close(fn(X), N)


def test_ensemble_recovers_a_known_constraint():
    train = _linear(0.7, seed=5)
    test = toy.generate("linear", 150, seed=6, theta=torch.tensor([0.7], dtype=torch.float64))[0]
    ens = learn_ensemble(train.X, train.U, seeds=[3, 4])
    assert ens.rank == 1
    assert tc.nppe(test.N, ens.projection(test.X), test.pi, test.U) < 1e-10


def test_ensemble_averages_the_majority_rank(two_constant_models):
    d = _linear(0.9)
    zero = tc.learn_constraints(d.X, d.U, max_rank=0)
    assert zero.rank == 0
    X = d.X[:5]
    ens = ConstraintEnsemble([*two_constant_models, zero])
    assert ens.rank == 1 and len(ens.used) == 2
    torch.testing.assert_close(ens.projection(X), ConstraintEnsemble(two_constant_models).projection(X))
    tie = ConstraintEnsemble([two_constant_models[0], zero])  # one each: the lower rank
    assert tie.rank == 0
    torch.testing.assert_close(tie.projection(X), torch.eye(2, dtype=X.dtype).expand(5, -1, -1))
    assert tie.constraint(X).shape == (5, 0, 2)
    assert "member_ranks=[1, 0]" in repr(tie)


def test_ensemble_bad_input(two_constant_models):
    with pytest.raises(ValueError, match="at least one member"):
        ConstraintEnsemble([])
    with pytest.raises(TypeError, match="not a LearnedConstraints"):
        ConstraintEnsemble([two_constant_models[0], "model"])
    batch = toy.generate("linear", 60, trials=2, seed=1)
    batched = tc.learn_constraints(batch.X, batch.U)
    with pytest.raises(ValueError, match="batched"):
        ConstraintEnsemble([batched])
    d3 = torch.rand(60, 3, dtype=torch.float64)
    other = tc.learn_constraints(d3, torch.rand(60, 2, dtype=torch.float64), max_rank=0)
    with pytest.raises(ValueError, match="state columns"):
        ConstraintEnsemble([two_constant_models[0], other])
    d = _linear(0.9)
    with pytest.raises(TypeError, match="seeds="):
        learn_ensemble(d.X, d.U, seed=1)
    with pytest.raises(ValueError, match="members"):
        learn_ensemble(d.X, d.U, members=0)
    with pytest.raises(ValueError, match="one problem"):
        learn_ensemble(batch.X, batch.U, members=2)


def test_ensemble_docstring_example():
    import doctest

    import torch_constraints.ensemble as mod

    assert doctest.testmod(mod, raise_on_error=False).failed == 0


def test_learn_ensemble_logs_one_run_per_member(tmp_path):
    d = _linear(0.4)
    ens = learn_ensemble(d.X, d.U, seeds=[0, 7], log_dir=tmp_path, run_name="ens")
    assert [Path(m.run_dir).name for m in ens.members] == ["ens-seed0", "ens-seed7"]
    assert all(any(Path(m.run_dir).glob("events.out.tfevents.*")) for m in ens.members)
    auto = learn_ensemble(d.X, d.U, members=2, log_dir=tmp_path / "auto")
    names = [Path(m.run_dir).name for m in auto.members]
    assert names[0].endswith("-ensemble-seed0") and names[1].endswith("-ensemble-seed1")


def _manifest(members) -> str:
    return json.dumps({"format": "torch_constraints.ensemble", "members": members})


def test_ensemble_save_and_load(tmp_path, two_constant_models):
    ens = ConstraintEnsemble(two_constant_models)
    ens.save(tmp_path / "ens")
    back = tc.load_ensemble(tmp_path / "ens")
    X = 2 * torch.rand(7, 2, dtype=torch.float64) - 1
    assert torch.equal(back.projection(X), ens.projection(X)) and back.rank == ens.rank
    with pytest.raises(FileNotFoundError, match="no ensemble directory"):
        tc.load_ensemble(tmp_path / "nowhere")
    two_constant_models[0].save(tmp_path / "one.pt")
    with pytest.raises(ValueError, match="a single model: use load"):
        tc.load_ensemble(tmp_path / "one.pt")
    names = json.loads((tmp_path / "ens" / "ensemble.json").read_text())["members"]
    (tmp_path / "ens" / names[1]).unlink()
    with pytest.raises(ValueError, match=f"{names[1]} .* is missing"):
        tc.load_ensemble(tmp_path / "ens")
    (tmp_path / "ens" / "ensemble.json").write_text('{"format": "x", "members": ["member_0.pt"]}')
    with pytest.raises(ValueError, match="not a torch_constraints ensemble manifest"):
        tc.load_ensemble(tmp_path / "ens")
    (tmp_path / "ens" / "ensemble.json").write_text(_manifest(["../x.pt"]))
    with pytest.raises(ValueError, match="not a torch_constraints ensemble manifest"):
        tc.load_ensemble(tmp_path / "ens")
    (tmp_path / "ens" / "ensemble.json").write_text("[1, 2]")
    with pytest.raises(ValueError, match="not a torch_constraints ensemble manifest"):
        tc.load_ensemble(tmp_path / "ens")
    (tmp_path / "ens" / "ensemble.json").write_text("not json")
    with pytest.raises(ValueError, match="no readable ensemble.json"):
        tc.load_ensemble(tmp_path / "ens")
    (tmp_path / "ens" / "member_0.pt").write_bytes(b"garbage")  # a version-1 manifest's name
    (tmp_path / "ens" / "ensemble.json").write_text(_manifest(["member_0.pt"]))
    with pytest.raises(ValueError, match="member_0.pt"):
        tc.load_ensemble(tmp_path / "ens")


def test_ensemble_save_over_an_earlier_one_replaces_it_whole(tmp_path, two_constant_models):
    a, b = two_constant_models
    folder = tmp_path / "ens"
    ConstraintEnsemble([a, b]).save(folder)
    first = set(p.name for p in folder.iterdir())
    ConstraintEnsemble([b]).save(folder)
    names = json.loads((folder / "ensemble.json").read_text())["members"]
    assert len(names) == 1 and not set(names) & first  # new names; the earlier members removed
    assert sorted(p.name for p in folder.glob("member_*")) == names
    X = 2 * torch.rand(5, 2, dtype=torch.float64) - 1
    assert torch.equal(tc.load_ensemble(folder).projection(X), ConstraintEnsemble([b]).projection(X))


def test_ensemble_refuses_a_member_file_of_another_save(tmp_path, two_constant_models):
    a, b = two_constant_models
    folder = tmp_path / "ens"
    ConstraintEnsemble([a, b]).save(folder)
    names = json.loads((folder / "ensemble.json").read_text())["members"]
    b.save(folder / names[0])  # a valid model file, but not the one the manifest names
    with pytest.raises(ValueError, match="not the model file that was saved"):
        tc.load_ensemble(folder)


def test_killed_ensemble_saves_leave_the_old_or_the_new_ensemble(tmp_path, two_constant_models):
    """Fault injection: a process saving two ensembles in turn into one folder is killed at
    random moments; the folder always loads as exactly one of them, never a mix."""
    from helpers import kill_during

    from torch_constraints.fileformat import load_checked

    a, b = two_constant_models
    first, second = ConstraintEnsemble([a, b, a]), ConstraintEnsemble([b, a, b])
    folder = tmp_path / "ens"

    def digests():
        names = json.loads((folder / "ensemble.json").read_text())["members"]
        return [load_checked(folder / n)[1] for n in names]

    first.save(folder)
    want_first = digests()
    second.save(folder)
    want_second = digests()
    assert want_first != want_second

    def loop():
        while True:
            first.save(folder)
            second.save(folder)

    def check():
        tc.load_ensemble(folder)  # whole: every member there and the manifest's
        assert digests() in (want_first, want_second)

    kill_during(loop, check)
    first.save(folder)  # a save after the kills leaves only its own files
    assert sorted(p.name for p in folder.iterdir() if not p.name.startswith(".")) == sorted(
        json.loads((folder / "ensemble.json").read_text())["members"] + ["ensemble.json"]
    )
    assert not list(folder.glob("*.tmp")) and not list(folder.glob(".*.tmp"))


def test_concurrent_ensemble_saves_to_one_folder(tmp_path, two_constant_models):
    """Two processes saving ensembles into one folder at the same time: every save succeeds
    and the folder holds one of them, whole."""
    a, b = two_constant_models
    folder = tmp_path / "ens"
    pids = []
    for members in ([a, b], [b, a, b]):
        pid = os.fork()
        if pid == 0:
            code = 1
            try:
                for _ in range(15):
                    ConstraintEnsemble(members).save(folder)
                code = 0
            finally:
                os._exit(code)
        pids.append(pid)
    codes = [os.waitstatus_to_exitcode(os.waitpid(pid, 0)[1]) for pid in pids]
    assert codes == [0, 0]
    assert len(tc.load_ensemble(folder)) in (2, 3)
