"""The ``torch-constraints`` command line: subcommands end to end (subprocesses) on tiny data,
and the one-line errors (exit status 2) of bad input."""

from __future__ import annotations

import contextlib
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import torch_constraints as tc
from torch_constraints import cli
from torch_constraints.systems import toy
from torch_constraints.systems.planar_arm import DEFAULT_URDF, PlanarArm

ENV = {**os.environ, "OMP_NUM_THREADS": "1"}
TOY_OPTS = ["--ns-basis", "9", "--constraint-basis", "4", "--quiet"]
ERR = re.compile(r"^torch-constraints: error: \S.*\n$")


def run_cli(*args, cwd=None, timeout=120):
    return subprocess.run(
        [sys.executable, "-m", "torch_constraints", *map(str, args)],
        capture_output=True,
        text=True,
        env=ENV,
        cwd=cwd,
        timeout=timeout,
    )


def call(capsys, *args) -> tuple[int, str, str]:
    """``cli.main`` in-process: (exit status, stdout, stderr)."""
    try:
        rc = cli.main([str(a) for a in args])
    except SystemExit as e:  # argparse: --help, usage errors
        rc = e.code
    out, err = capsys.readouterr()
    return rc, out, err


def assert_error(rc, err, *fragments):
    assert rc == 2, err
    assert ERR.match(err), repr(err)  # exactly one line, no traceback
    for f in fragments:
        assert f in err, err


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """Toy (linear policy, rank 1) as .csv and .npz with truth; planar arm (x, z task) as .npz."""
    d = tmp_path_factory.mktemp("data")
    t = toy.generate("linear", 60, seed=0)
    X, U = t.X[0].numpy(), t.U[0].numpy()
    truth = {k: getattr(t, k)[0].numpy() for k in ("N", "pi", "u_ns", "u_ts")}
    tc.io.write_csv(d / "toy.csv", X, U)
    np.savez(d / "toy.npz", X=X, U=U, **truth)
    a = PlanarArm().generate("xz", 4, 10, seed=0)
    arm = {k: getattr(a, k).numpy() for k in ("X", "U", "N", "pi", "u_ns", "u_ts")}
    np.savez(d / "arm.npz", groups=a.traj.numpy(), **arm)
    return d


@pytest.fixture(scope="module")
def toy_model(data):
    """``fit toy.csv`` in a subprocess: (model path, stdout)."""
    model = data / "toy.pt"
    r = run_cli("fit", data / "toy.csv", "--out", model, *TOY_OPTS)
    assert r.returncode == 0, r.stderr
    return model, r.stdout


# ----------------------------------------------------------------------------- end to end
def test_fit_csv(toy_model):
    model, out = toy_model
    m = tc.load(model)
    printed = int(re.search(r"^rank (\d+) ", out, re.M).group(1))
    assert printed == m.rank == 1  # the toy's linear constraint has rank 1
    assert "eq. (10)" in out and f"saved {model}" in out
    meta = json.loads((model.parent / "toy.pt.json").read_text())
    assert meta["rank"] == 1 and meta["features"] is None and meta["options"]["ns_basis"] == 9


def test_fit_refine_eq10(data, tmp_path, capsys):
    """``--refine eq10`` reaches the library's option: the saved model is the refitted one."""
    out = tmp_path / "refined.pt"
    rc, _, err = call(
        capsys, "fit", data / "toy.csv", "--out", out, *TOY_OPTS, "--refine", "eq10", "--method", "paper"
    )
    assert rc == 0, err
    meta = json.loads((tmp_path / "refined.pt.json").read_text())
    assert meta["options"]["refine"] == "eq10" and tc.load(out).config["refine"] == "eq10"
    rec = tc.io.read_recording(data / "toy.csv")
    X, U = torch.as_tensor(rec.X), torch.as_tensor(rec.U)
    want = tc.learn_constraints(X, U, ns_basis=9, constraint_basis=4, refine="eq10", method="paper")
    assert torch.allclose(tc.load(out).projection(X), want.projection(X), atol=1e-12)
    assert call(capsys, "fit", data / "toy.csv", "--out", out, "--refine", "joint")[0] == 2


def test_evaluate_npz_matches_library(data, toy_model, capsys):
    model, _ = toy_model
    r = run_cli("evaluate", model, data / "toy.npz", "--json")
    assert r.returncode == 0, r.stderr
    got = json.loads(r.stdout)
    with np.load(data / "toy.npz") as f:
        arrays = {k: f[k] for k in f.files}
    X, U = arrays.pop("X"), arrays.pop("U")
    want = tc.evaluate(tc.load(model), X, U, **arrays)
    assert got["rank"] == int(want["rank"]) == 1
    for k in ("NPPE", "NPOE", "NNCE"):
        assert got["metrics"][k] == pytest.approx(float(want[k]), rel=1e-12, abs=1e-300)
    assert got["missing_truth"] == {} and got["eq10"] >= 0
    # the text form prints the same numbers, named by their equations
    rc, out, _ = call(capsys, "evaluate", model, data / "toy.npz")
    assert rc == 0
    assert f"NPPE (eq. 14): {float(want['NPPE']):.4g}" in out
    assert "NPOE (eq. 15)" in out and "NNCE (eq. 16)" in out and "rank 1" in out


def test_fit_with_policy_and_its_metrics(data, tmp_path):
    model = tmp_path / "pol.pt"
    r = run_cli("fit", data / "toy.npz", "--out", model, "--policy", "rbf", *TOY_OPTS)
    assert r.returncode == 0, r.stderr
    m = tc.load(model)
    r = run_cli("evaluate", model, data / "toy.npz", "--json")
    assert r.returncode == 0, r.stderr
    got = json.loads(r.stdout)["metrics"]
    with np.load(data / "toy.npz") as f:
        arrays = {k: f[k] for k in f.files}
    want = tc.evaluate(m, arrays.pop("X"), arrays.pop("U"), **arrays)
    assert got["NCPE"] == pytest.approx(float(want["NCPE"]), rel=1e-12)
    assert got["NUPE"] == pytest.approx(float(want["NUPE"]), rel=1e-12)


def test_evaluate_without_truth_says_what_is_absent(data, toy_model, capsys):
    rc, out, _ = call(capsys, "evaluate", toy_model[0], data / "toy.csv")
    assert rc == 0
    assert "NPPE: no ground truth in toy.csv (absent: N, pi)" in out
    assert "NNCE: no ground truth in toy.csv (absent: u_ns)" in out
    assert "eq. (10)" in out


def test_fit_jacobian_features_and_evaluate(data, tmp_path, capsys):
    model = tmp_path / "arm.pt"
    args = ["--features", "jacobian", "--urdf", DEFAULT_URDF, "--link", "end_effector"]
    r = run_cli(
        "fit", data / "arm.npz", "-o", model, *args, "--ns-basis", "8", "--constraint-basis", "4", "-q"
    )
    assert r.returncode == 0, r.stderr
    assert "end_effector:v_x, end_effector:v_z, end_effector:w_y" in r.stdout
    spec = json.loads((tmp_path / "arm.pt.json").read_text())["features"]
    assert spec["rows"] == [0, 2, 4] and spec["joints"] == ["joint1", "joint2", "joint3"]
    features, _ = cli.jacobian_features(spec["urdf"], spec["links"], spec["joints"], spec["rows"])
    m = tc.load(model, features=features)
    assert m.algorithm == 1 and int(re.search(r"^rank (\d+) ", r.stdout, re.M).group(1)) == m.rank
    rc, out, err = call(capsys, "evaluate", model, data / "arm.npz", "--json")
    assert rc == 0, err
    with np.load(data / "arm.npz") as f:
        a = {k: f[k] for k in f.files if k != "groups"}
    want = tc.evaluate(m, a.pop("X"), a.pop("U"), **a)
    assert json.loads(out)["metrics"]["NPPE"] == pytest.approx(float(want["NPPE"]), rel=1e-12)
    # the model file holds its JacobianRows: without the sidecar, the same evaluation, and
    # tc.load rebuilds the features by itself
    (tmp_path / "arm.pt.json").unlink()
    rc, out2, err = call(capsys, "evaluate", model, data / "arm.npz", "--json")
    assert rc == 0, err
    assert json.loads(out2)["metrics"] == json.loads(out)["metrics"]
    alone = tc.load(model)
    Xa = torch.as_tensor(np.load(data / "arm.npz")["X"])
    assert alone.features.row_names == spec["row_names"]
    assert torch.equal(alone.projection(Xa), m.projection(Xa))


def test_jacobian_features_are_the_planar_task_rows():
    """Non-zero rows of the planar arm's 6xD Jacobian: v_x, v_z, w_y = (x, z, -psi) rows."""
    features, spec = cli.jacobian_features(DEFAULT_URDF, ["end_effector"])
    assert spec["rows"] == [0, 2, 4]
    q = PlanarArm().sample_start(5, torch.Generator().manual_seed(1))
    J = PlanarArm().task(q)[1]
    torch.testing.assert_close(features(q), J * torch.tensor([1.0, 1.0, -1.0])[:, None])


def test_help(capsys):
    rc, out, _ = call(capsys, "--help")
    assert rc == 0 and "fit" in out and "evaluate" in out
    for sub in ("fit", "evaluate"):
        rc, out, _ = call(capsys, sub, "--help")
        assert rc == 0 and "usage: torch-constraints " + sub in out


def test_no_reproduce_subcommand(capsys):
    """The experiment scripts run through experiments/run.py; the library knows nothing of them."""
    rc, out, _ = call(capsys, "--help")
    assert "reproduce" not in out and "experiments" not in out
    rc, _, err = call(capsys, "reproduce", "table1")
    assert_error(rc, err, "invalid choice: 'reproduce'")
    assert not any(hasattr(cli, a) for a in ("cmd_reproduce", "EXPERIMENTS", "EXPERIMENTS_DIR", "QUICK_DIR"))


# ----------------------------------------------------------------------------- bad input
def test_missing_file_console_script(tmp_path):
    """The installed ``torch-constraints`` (else ``-m``): one line on stderr, status 2."""
    script = Path(sys.executable).with_name("torch-constraints")
    cmd = [str(script)] if script.is_file() else [sys.executable, "-m", "torch_constraints"]
    args = ["fit", tmp_path / "nope.csv", "--out", tmp_path / "m.pt"]
    r = subprocess.run([*cmd, *map(str, args)], capture_output=True, text=True, env=ENV, timeout=60)
    assert_error(r.returncode, r.stderr, "no data file at", "nope.csv")
    assert r.stdout == ""


def test_csv_missing_u_column(tmp_path, capsys):
    p = tmp_path / "bad.csv"
    p.write_text("x0,x1,u1\n0,1,2\n1,2,3\n")
    rc, _, err = call(capsys, "fit", p, "--out", tmp_path / "m.pt")
    assert_error(rc, err, "bad.csv: missing column(s) u0")
    p.write_text("x0,x1\n0,1\n")
    rc, _, err = call(capsys, "fit", p, "--out", tmp_path / "m.pt")
    assert_error(rc, err, "no u0, u1, … columns")


def test_csv_nan_row(tmp_path, capsys):
    p = tmp_path / "nan.csv"
    rows = "\n".join(f"{i},{i + 1},{i % 3},1" for i in range(6)).split("\n")
    rows[3] = "3,4,nan,1"  # line 5 of the file (line 1 is the header)
    p.write_text("x0,x1,u0,u1\n" + "\n".join(rows) + "\n")
    rc, _, err = call(capsys, "fit", p, "--out", tmp_path / "m.pt")
    assert_error(rc, err, "NaN/Inf in 1 row(s), at line(s) 5", "column u0 = 'nan'")


def test_csv_other_problems(tmp_path, capsys):
    cases = {
        "x0,u0\n1,2\n3\n": "line 3 has 1 fields",
        "x0,u0\n1,abc\n": "line 2, column u0: not a number: 'abc'",
        "x0,x0,u0\n1,2,3\n": "duplicate column(s) 'x0'",
    }
    for i, (text, msg) in enumerate(cases.items()):
        p = tmp_path / f"c{i}.csv"
        p.write_text(text)
        rc, _, err = call(capsys, "fit", p, "--out", tmp_path / "m.pt")
        assert_error(rc, err, msg)


def test_npz_row_mismatch_and_nan(tmp_path, capsys):
    p = tmp_path / "bad.npz"
    np.savez(p, X=np.zeros((5, 2)), U=np.ones((4, 2)))
    rc, _, err = call(capsys, "fit", p, "--out", tmp_path / "m.pt")
    assert_error(rc, err, "bad.npz: X has 5 rows but U has 4")
    U = np.ones((5, 2))
    U[2, 1] = np.inf
    np.savez(p, X=np.zeros((5, 2)), U=U)
    rc, _, err = call(capsys, "fit", p, "--out", tmp_path / "m.pt")
    assert_error(rc, err, "U has NaN/Inf in 1 row(s), at index(es) 2 (0-based)")
    np.savez(p, X=np.zeros((5, 2)), U=np.ones((5, 2)), N=np.zeros((5, 2)))
    rc, _, err = call(capsys, "fit", p, "--out", tmp_path / "m.pt")
    assert_error(rc, err, "N must have shape (N, Q, Q) = (5, 2, 2), got (5, 2)")


def test_bad_options(data, tmp_path, capsys):
    m = tmp_path / "m.pt"
    csv = data / "toy.csv"
    cases = [
        (["fit", csv, "--out", m, "--bogus"], "unrecognized arguments: --bogus"),
        (["fit", csv], "the following arguments are required: --out"),
        (["fit", csv, "--out", m, "--ns-basis", "0"], "argument --ns-basis: expected a positive integer"),
        (["fit", csv, "--out", m, "--max-rank", "-1"], "argument --max-rank"),
        (["fit", csv, "--out", m, "--features", "rbf"], "invalid choice: 'rbf'"),
        (
            ["fit", csv, "--out", m, "--ns-basis", "500"],
            "ns_basis=500 basis functions but only 60 data points",
        ),
        (["fit", csv, "--out", tmp_path / "no" / "m.pt"], "does not exist"),
        (["fit", csv, "--out", m, "--features", "jacobian"], "needs --urdf FILE and --link NAME"),
        (["fit", csv, "--out", m, "--urdf", DEFAULT_URDF], "need --features jacobian"),
        (["fit", csv, "--out", m, "--device", "nonsense"], "--device 'nonsense'"),
        (["frobnicate"], "invalid choice: 'frobnicate'"),
        ([], "the following arguments are required: COMMAND"),
    ]
    if not torch.cuda.is_available():
        cases.append((["fit", csv, "--out", m, "--device", "cuda"], "CUDA is not available"))
    for args, msg in cases:
        rc, _, err = call(capsys, *args)
        assert_error(rc, err, msg)
    assert not m.exists()


def test_debug_env_shows_the_traceback(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCH_CONSTRAINTS_DEBUG", "1")
    with pytest.raises(cli.CLIError, match="no data file at"):
        cli.main(["fit", str(tmp_path / "nope.csv"), "--out", str(tmp_path / "m.pt")])


def test_jacobian_errors(data, tmp_path, capsys):
    base = ["fit", data / "toy.csv", "--out", tmp_path / "m.pt", "--features", "jacobian"]
    rc, _, err = call(capsys, *base, "--urdf", DEFAULT_URDF, "--link", "end_effector")
    assert_error(rc, err, "P=2 state and Q=2 action columns", "D=3 joints")
    rc, _, err = call(capsys, *base, "--urdf", DEFAULT_URDF, "--link", "hand")
    assert_error(rc, err, "unknown link 'hand'")
    rc, _, err = call(capsys, *base, "--urdf", tmp_path / "none.urdf", "--link", "x")
    assert_error(rc, err, "URDF file not found")


def test_evaluate_dimension_mismatch_and_bad_model(data, toy_model, tmp_path, capsys):
    rc, _, err = call(capsys, "evaluate", toy_model[0], data / "arm.npz")
    assert_error(rc, err, "P=3 state and Q=3 action columns", "trained on P=2 and Q=2")
    rc, _, err = call(capsys, "evaluate", tmp_path / "none.pt", data / "toy.npz")
    assert_error(rc, err, "no model file at")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a model")
    rc, _, err = call(capsys, "evaluate", junk, data / "toy.npz")
    assert_error(rc, err, "not a readable torch_constraints model file")


def test_fit_method_joint(data, tmp_path, capsys):
    """``--method joint`` reaches the library's option and is recorded in the saved model."""
    out = tmp_path / "joint.pt"
    rc, _, err = call(capsys, "fit", data / "toy.csv", "--out", out, *TOY_OPTS, "--method", "joint")
    assert rc == 0, err
    meta = json.loads((tmp_path / "joint.pt.json").read_text())
    assert meta["options"]["method"] == "joint" and tc.load(out).config["method"] == "joint"
    rec = tc.io.read_recording(data / "toy.csv")
    X, U = torch.as_tensor(rec.X), torch.as_tensor(rec.U)
    want = tc.learn_constraints(X, U, ns_basis=9, constraint_basis=4, method="joint")
    assert torch.allclose(tc.load(out).projection(X), want.projection(X), atol=1e-12)


def test_killed_fit_leaves_a_model_and_its_own_sidecar(data, tmp_path, capsys):
    """Fault injection: ``fit --out`` of two Algorithm 1 models (two URDFs) in turn over one
    path, killed at random moments (the learning itself is replaced by the finished models, so
    the kills land in the writes). Afterwards ``evaluate`` loads exactly one of them with its
    own URDF, or refuses with a clear error; never a model with the other's sidecar."""
    from helpers import kill_during

    import torch_constraints.api as api

    longer = tmp_path / "longer.urdf"  # the same arm with a longer first link
    longer.write_text(
        Path(DEFAULT_URDF).read_text().replace('<origin xyz="1.0 0 0"', '<origin xyz="1.3 0 0"', 1)
    )
    opts = ["--link", "end_effector", "--ns-basis", "8", "--constraint-basis", "4", "-q"]
    fits = []
    for urdf in (DEFAULT_URDF, longer):
        out = tmp_path / f"{Path(urdf).stem}.pt"
        rc, _, err = call(
            capsys, "fit", data / "arm.npz", "-o", out, "--features", "jacobian", "--urdf", urdf, *opts
        )
        assert rc == 0, err
        model, spec = cli._load_model(out, None, None)
        fits.append((str(urdf), model, json.loads(Path(f"{out}.json").read_text())["model_sha256"]))
    assert fits[0][2] != fits[1][2]
    target = tmp_path / "m.pt"
    urdf_of = {digest: urdf for urdf, _, digest in fits}

    def loop():
        with open(os.devnull, "w") as null, contextlib.redirect_stdout(null):
            while True:
                for urdf, model, _ in fits:
                    api.learn_constraints = lambda *a, _m=model, **k: _m  # (in the child only)
                    cli.main(
                        [
                            "fit",
                            str(data / "arm.npz"),
                            "-o",
                            str(target),
                            "--features",
                            "jacobian",
                            "--urdf",
                            urdf,
                            *opts,
                        ]
                    )

    def check():
        from torch_constraints.fileformat import load_checked

        if not target.exists():
            return
        try:
            _, spec = cli._load_model(target, None, None)
        except cli.CLIError as e:
            assert "belongs to another fit" in str(e) or "sidecar" in str(e), e
            return
        assert urdf_of[load_checked(target, features=lambda X: X)[1]] in spec["source"]

    kill_during(loop, check)


def test_evaluate_refuses_a_sidecar_of_another_fit(data, tmp_path, capsys):
    """A sidecar is tied to its model by the model's SHA-256: the sidecar of an earlier fit
    (a fit killed between the two writes left one) is refused, not used with wrong URDF."""
    m = tmp_path / "m.pt"
    rc, _, err = call(capsys, "fit", data / "toy.csv", "-o", m, *TOY_OPTS)
    assert rc == 0, err
    old = (tmp_path / "m.pt.json").read_text()
    rc, _, err = call(capsys, "fit", data / "toy.csv", "-o", m, *TOY_OPTS, "--seed", "1")
    assert rc == 0, err
    assert json.loads(old)["model_sha256"] != json.loads((tmp_path / "m.pt.json").read_text())["model_sha256"]
    (tmp_path / "m.pt.json").write_text(old)
    rc, _, err = call(capsys, "evaluate", m, data / "toy.npz")
    assert_error(rc, err, "m.pt.json belongs to another fit than")
    assert oct((tmp_path / "m.pt").stat().st_mode & 0o777) == oct(0o666 & ~_umask())


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def test_progress_bars_stay_out_of_logs(data, tmp_path):
    """Without ``-q`` but with the output going to a pipe (a log), no progress bar is drawn:
    no carriage returns, the same lines as with ``-q``."""
    opts = ["--ns-basis", "9", "--constraint-basis", "4"]
    loud = run_cli("fit", data / "toy.csv", "-o", tmp_path / "a.pt", *opts)
    quiet = run_cli("fit", data / "toy.csv", "-o", tmp_path / "b.pt", *opts, "-q")
    assert loud.returncode == 0 and quiet.returncode == 0, loud.stderr + quiet.stderr
    assert "\r" not in loud.stderr + loud.stdout and loud.stderr == quiet.stderr == ""


def test_fit_and_evaluate_print_eq10_in_one_unit(data, tmp_path, capsys):
    """For the same model and data, ``fit`` (at the chosen rank) and ``evaluate`` report the
    same eq. (10) number (they differed by the number of points and u's mean)."""
    m = tmp_path / "m.pt"
    rc, out, err = call(capsys, "fit", data / "toy.csv", "-o", m, *TOY_OPTS)
    assert rc == 0, err
    rank = int(re.search(r"^rank (\d+) ", out, re.M).group(1))
    line = next(x for x in out.splitlines() if x.startswith("eq. (10)"))
    assert "per point, in units of mean ||u||^2" in line
    printed = dict(kv.split(": ") for kv in line.split("rank): ")[1].split("  "))
    rc, out, err = call(capsys, "evaluate", m, data / "toy.npz", "--json")
    assert rc == 0, err
    assert float(printed[str(rank)]) == pytest.approx(json.loads(out)["eq10"], rel=1e-3)
    rc, out, _ = call(capsys, "evaluate", m, data / "toy.npz")
    assert "per point, in units of mean ||u||^2" in out


def test_inspect_names_the_rows(data, tmp_path, capsys):
    """``inspect`` of an Algorithm 1 model names the candidate rows its selection picks (the arm
    data's task is (x, z): rows v_x, v_z), without the sidecar."""
    m = tmp_path / "arm.pt"
    args = ["--features", "jacobian", "--urdf", DEFAULT_URDF, "--link", "end_effector", "-q"]
    rc, _, err = call(
        capsys, "fit", data / "arm.npz", "-o", m, *args, "--ns-basis", "8", "--constraint-basis", "4"
    )
    assert rc == 0, err
    (tmp_path / "arm.pt.json").unlink()
    rc, out, err = call(capsys, "inspect", m, "--at", "0.3,1.2,0.1")
    assert rc == 0, err
    assert "rank 2 (Algorithm 1)" in out and "rows ≈ (end_effector:v_x, end_effector:v_z)" in out
    assert "rows at x = (0.3, 1.2, 0.1)" in out
    rc, _, err = call(capsys, "inspect", m, "--at", "1,2")
    assert_error(rc, err, "--at has 2 values; the model takes P=3")


def test_fit_own_csv_columns(tmp_path, capsys):
    """A recording as it comes: its own column names (``--x-cols q0:q1``, ``--u-cols``,
    ``--group-col``), ``;`` separated, other columns not read and named in a note; the model
    is the one of the same data in the default layout."""
    t = toy.generate("linear", 60, seed=0)[0]
    X, U = t.X.numpy(), t.U.numpy()
    Xl, Ul = X.tolist(), U.tolist()
    own = tmp_path / "own.csv"
    lines = ["time;q0;q1;dq0;dq1;trial"] + [
        f"{0.1 * n};{Xl[n][0]!r};{Xl[n][1]!r};{Ul[n][0]!r};{Ul[n][1]!r};{n // 10}" for n in range(60)
    ]
    own.write_text("\n".join(lines) + "\n")
    plain = tmp_path / "plain.csv"
    tc.io.write_csv(plain, X, U, np.arange(60) // 10)
    opts = [*TOY_OPTS]
    rc, out, err = call(
        capsys,
        "fit",
        own,
        "-o",
        tmp_path / "a.pt",
        "--x-cols",
        "q0:q1",
        "--u-cols",
        "dq0,dq1",
        "--group-col",
        "trial",
        *opts,
    )
    assert rc == 0, err
    assert "6 groups" in out and "note: column(s) not read: time" in out
    rc, _, err = call(capsys, "fit", plain, "-o", tmp_path / "b.pt", *opts)
    assert rc == 0, err
    Xt = torch.as_tensor(X)
    assert torch.equal(tc.load(tmp_path / "a.pt").projection(Xt), tc.load(tmp_path / "b.pt").projection(Xt))
    rc, _, err = call(capsys, "fit", own, "-o", tmp_path / "c.pt", "--x-cols", "q0:q3", *opts)
    assert_error(rc, err, "x_cols: no column(s) 'q2', 'q3'")


# ----------------------------------------------------------------------------- parity with the API
def test_fit_members_is_the_librarys_ensemble(data, tmp_path, capsys):
    """``fit --members 3`` writes the seed ensemble of ``learn_ensemble`` (seeds 5, 6, 7) as a
    folder; ``evaluate`` and ``inspect`` read it; a file in the way is refused."""
    out = tmp_path / "ens"
    rc, printed, err = call(
        capsys, "fit", data / "toy.npz", "-o", out, *TOY_OPTS, "--members", "3", "--seed", "5"
    )
    assert rc == 0, err
    assert "ensemble of 3 fits (seeds 5..7): rank 1" in printed
    ens = tc.load_ensemble(out)
    rec = tc.io.read_recording(data / "toy.npz")
    want = tc.learn_ensemble(rec.X, rec.U, seeds=[5, 6, 7], ns_basis=9, constraint_basis=4)
    assert [m.rank for m in ens.members] == [m.rank for m in want.members]
    torch.testing.assert_close(ens.projection(rec.X), want.projection(rec.X), rtol=0, atol=1e-12)
    rc, printed, err = call(capsys, "evaluate", out, data / "toy.npz", "--json")
    assert rc == 0, err
    got = json.loads(printed)
    lib = tc.evaluate(want, rec.X, rec.U, **rec.truth)
    assert got["members"] == 3 and got["rank"] == 1
    for k in ("NPPE", "NPOE", "NNCE", "eq10"):
        value = got["metrics"][k] if k != "eq10" else got["eq10"]
        assert value == pytest.approx(float(lib[k]), rel=1e-9, abs=1e-300)
    rc, printed, err = call(capsys, "inspect", out)
    assert rc == 0 and "ensemble of 3 fits: rank 1 (member ranks [1, 1, 1])" in printed
    (tmp_path / "file.pt").write_bytes(b"x")
    rc, _, err = call(capsys, "fit", data / "toy.npz", "-o", tmp_path / "file.pt", "--members", "2")
    assert_error(rc, err, "is a file; --members 2 writes a folder")
    rc, _, err = call(capsys, "fit", data / "toy.npz", "-o", out, "--members", "0")
    assert rc == 2 and "expected a positive integer" in err


def test_fit_row_model_and_threads(data, tmp_path, capsys):
    """``--row-model constant`` reaches the library (the model's rows are state-independent
    and equal those of the API call); ``--threads 1`` sets torch's thread count."""
    out = tmp_path / "const.pt"
    n = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        rc, _, err = call(
            capsys, "fit", data / "toy.npz", "-o", out, *TOY_OPTS, "--row-model", "constant", "--threads", "1"
        )
        assert rc == 0, err
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(n)
    m = tc.load(out)
    assert m.config["row_model"] == "constant"
    rec = tc.io.read_recording(data / "toy.npz")
    want = tc.learn_constraints(rec.X, rec.U, ns_basis=9, constraint_basis=4, row_model="constant")
    torch.testing.assert_close(m.projection(rec.X), want.projection(rec.X), rtol=0, atol=1e-12)
    A = m.constraint(rec.X)
    torch.testing.assert_close(A, A[:1].expand_as(A), rtol=0, atol=1e-12)  # one row everywhere
    rc, _, err = call(capsys, "fit", data / "toy.npz", "-o", out, "--row-model", "mixed")
    assert rc == 2 and "invalid choice: 'mixed'" in err


@pytest.mark.parametrize("suffix", [".npz", ".csv"])
def test_predict_writes_the_models_predictions(data, toy_model, tmp_path, capsys, suffix):
    model, _ = toy_model
    out = tmp_path / f"pred{suffix}"
    rc, printed, err = call(capsys, "predict", model, data / "toy.npz", "--out", out)
    assert rc == 0, err
    assert f"wrote {out}: 60 states, N~ (2x2), A~ (1x2), u~_ns" in printed
    m = tc.load(model)
    X = torch.as_tensor(tc.io.read_recording(data / "toy.npz").X)
    want = {"N": m.projection(X), "A": m.constraint(X), "u_ns": m.null_space_component(X)}
    if suffix == ".npz":
        with np.load(out) as f:
            got = {k: torch.as_tensor(f[k]) for k in ("N", "A", "u_ns", "X")}
    else:
        import csv

        with open(out) as f:
            rows = list(csv.reader(f))
        head, body = rows[0], torch.tensor([[float(v) for v in r] for r in rows[1:]], dtype=torch.float64)
        assert head == ["x0", "x1", "N0_0", "N0_1", "N1_0", "N1_1", "A0_0", "A0_1", "u_ns0", "u_ns1"]
        got = {"X": body[:, :2], "N": body[:, 2:6].view(-1, 2, 2), "A": body[:, 6:8].view(-1, 1, 2)}
        got["u_ns"] = body[:, 8:]
    assert torch.equal(got["X"], X)
    for k, v in want.items():
        assert torch.equal(got[k], v), k  # written exactly (repr of float64 in the CSV)
    rc, _, err = call(capsys, "predict", model, data / "toy.npz", "--out", tmp_path / "pred.txt")
    assert_error(rc, err, "give a .npz or .csv file name")
    rc, _, err = call(capsys, "predict", model, data / "arm.npz", "--out", out)
    assert_error(rc, err, "has P=3 state columns, but the model takes P=2")
