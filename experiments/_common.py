"""The one module the experiment scripts share (no script imports another script).

Helpers (evaluation on test data, Markdown output, ``parse_args`` with ``--threads`` and
``--results-dir``, timing, the machine), and the set-ups that more than one script uses: the
planar arm's data and Fig. 5's learning and rollouts (``table2.py``, ``fig5.py`` and their
ablations), the AR10 hand's settings and rollouts (``ar10.py``, ``ablations/learnt_policy.py``).
Scripts in ``experiments/ablations/`` import it with ``experiments/`` put on ``sys.path``.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import time
from pathlib import Path
from typing import TYPE_CHECKING

import torch

import torch_constraints as tc
from torch_constraints import control

if TYPE_CHECKING:  # imported where used: the toy scripts need no kinematics
    from torch_constraints.systems.ar10 import AR10Hand
    from torch_constraints.systems.planar_arm import PlanarArm

#: The committed results (``experiments/results/``): where the scripts write unless given
#: ``--results-dir``. Scripts write through :func:`write` and :func:`result_path` only.
COMMITTED_RESULTS = Path(__file__).resolve().parent / "results"
_results_dir = COMMITTED_RESULTS
NAN = math.nan


def evaluate(model: tc.LearnedConstraints, test) -> dict[str, torch.Tensor]:
    """NNCE, NPPE, NPOE (eq. 14–16) of a (batched) model on test data with ground truth."""
    N_learnt = model.projection(test.X)
    return {
        "NNCE": tc.nnce(test.u_ns, model.null_space_component(test.X), test.U),
        "NPPE": tc.nppe(test.N, N_learnt, test.pi, test.U),
        "NPOE": tc.npoe(N_learnt, test.u_ns, test.u_ts, test.U),
    }


def fmt(x: torch.Tensor, scale: float = 100.0) -> str:
    """``mean ± s.d. (median)`` of ``x * scale`` in compact notation."""
    x = x.double() * scale
    return f"{g(x.mean())} ± {g(x.std())} ({g(x.median())})"


def g(v) -> str:
    v = float(v)
    if v == 0 or 1e-3 <= abs(v) < 1e3:
        return f"{v:.3g}"
    return f"{v:.2e}"


class Timer:
    def __enter__(self):
        self.t0 = time.perf_counter()
        return self

    def __exit__(self, *exc):
        self.seconds = time.perf_counter() - self.t0


def machine() -> str:
    """The platform a results file was made on. The CPU's vector extension is named because
    torch's kernels (and so the rounding) depend on it: chaotic fits (``fig5_sensitivity.md``)
    can differ between an AVX2 and an AVX-512 machine at the same seed and thread count."""
    cpu = platform.processor() or platform.machine()
    simd = torch.backends.cpu.get_cpu_capability()
    return f"{cpu} {simd}, {torch.get_num_threads()} torch threads, torch {torch.__version__}"


def results_dir() -> Path:
    """The folder this run writes its results files to: ``--results-dir``, else
    ``experiments/results`` (the committed results)."""
    return _results_dir


def result_path(name: str) -> Path:
    """Path of the results file ``name`` in :func:`results_dir` (the folder is created)."""
    _results_dir.mkdir(parents=True, exist_ok=True)
    return _results_dir / name


def write(name: str, text: str) -> Path:
    path = result_path(name)
    path.write_text(text)
    print(f"wrote {path}")
    return path


def parse_args(ap: argparse.ArgumentParser, argv, threads: int) -> argparse.Namespace:
    """``ap.parse_args(argv)`` with ``--threads`` and ``--results-dir`` added and applied
    (``torch.set_num_threads``; the folder of :func:`write` and :func:`result_path`).

    The default of ``--threads`` is the thread count the committed results file was made with:
    results change at the rounding level with it, and Algorithm 2's arm rows follow such changes
    chaotically (README, `fig5_sensitivity.md`), so the command a results file names reproduces
    it only with the same count — whatever the machine's core count.
    """
    global _results_dir
    ap.add_argument(
        "--threads",
        type=int,
        default=threads,
        help=f"torch threads (default {threads}: as the committed results)",
    )
    ap.add_argument(
        "--results-dir",
        type=Path,
        default=None,
        metavar="DIR",
        help="write the results files here (default: experiments/results, the committed ones)",
    )
    args = ap.parse_args(argv)
    if args.threads < 1:
        ap.error(f"--threads must be at least 1, got {args.threads}")
    torch.set_num_threads(args.threads)
    _results_dir = COMMITTED_RESULTS if args.results_dir is None else args.results_dir.resolve()
    return args


def machine_probe() -> tuple[float, float]:
    """How fast this machine is right now, library-independent: dense float64 GFLOP/s (batched
    32x150 @ 150x32 products, the size of a step-1 Gauss-Newton matrix) and microseconds per
    small torch op (Python dispatch). Shared machines drift 2x within an hour: the probe,
    taken before and after, says how to read the other figures."""
    A = torch.rand(400, 32, 150, dtype=torch.float64)
    with Timer() as t:
        for _ in range(20):
            A @ A.transpose(1, 2)
    gflops = 20 * 400 * 2 * 32 * 32 * 150 / t.seconds / 1e9
    x = torch.rand(16, dtype=torch.float64)
    with Timer() as t:
        for _ in range(20000):
            x = x * 1.0
    return gflops, t.seconds / 20000 * 1e6


def state_dependent_data():
    """Train and test sets of Table I's state-dependent check (``table1.py``): a(x) at the angle
    pi/3 + 0.6 x1 + 0.4 x2, the linear null-space policy, 20 trials of 500 points."""
    from torch_constraints.systems import toy

    kw = dict(trials=20, constraint="state_dependent")
    return toy.generate("linear", 500, seed=21, **kw), toy.generate("linear", 500, seed=22, **kw)


def learn_paper(*args, **kw) -> tc.LearnedConstraints:
    """``learn_constraints`` with ``method="paper"``: the ablations investigate the paper's
    steps (their results were made when it was the default; the default is now "joint")."""
    return tc.learn_constraints(*args, method="paper", **kw)


def warm_up() -> None:
    """One tiny fit, so that one-off library initialisation is not timed."""
    g_ = torch.Generator().manual_seed(0)
    X = torch.rand(40, 2, generator=g_, dtype=torch.float64)
    tc.learn_constraints(
        X, torch.randn(40, 2, generator=g_, dtype=torch.float64), ns_basis=4, constraint_basis=4
    )


class Batch:
    """B data sets stacked along a leading batch dimension (``X, U, N, pi, u_ns, u_ts``), and
    ``q0 (B * n_traj, D)``: the start states of all their trajectories."""

    def __init__(self, datas):
        for key in ("X", "U", "N", "pi", "u_ns", "u_ts"):
            setattr(self, key, torch.stack([getattr(d, key) for d in datas]))
        self.q0 = torch.cat([d.q_traj[:, 0] for d in datas])


# ----------------------------------------------------------------- planar arm (§IV-B)
#: One data set of the planar arm: trajectories x steps (Table II and Fig. 5; paper §IV-B).
ARM_N_TRAJ, ARM_N_STEPS = 50, 50
#: the trajectory of every sample of one arm data set (validation by trajectory, ``groups=``)
ARM_GROUPS = torch.arange(ARM_N_TRAJ * ARM_N_STEPS) // ARM_N_STEPS


def table2_data(arm, selection: str, ids) -> tuple[Batch, Batch]:
    """Table II's training and test sets of the trials ``ids`` (seeds ``2i`` and ``2i + 1``)."""
    train = Batch([arm.generate(selection, ARM_N_TRAJ, ARM_N_STEPS, seed=2 * i) for i in ids])
    test = Batch([arm.generate(selection, ARM_N_TRAJ, ARM_N_STEPS, seed=2 * i + 1) for i in ids])
    return train, test


def table2_sets(trials: int):
    """``(selection, train, test)`` per task space of Table II: its first ``trials`` trials."""
    from torch_constraints.systems.planar_arm import PAPER_SELECTIONS, PlanarArm  # kinematics: only here

    arm = PlanarArm()
    for sel in PAPER_SELECTIONS:
        yield (sel, *table2_data(arm, sel, range(trials)))


#: Table II's row names and its NPPE means (x 1e-2: learn a, learn lambda), the paper's.
TABLE2_LABEL = {"xz": "Λ(x,z)", "xpsi": "Λ(x,ψ)", "zpsi": "Λ(z,ψ)"}
TABLE2_PAPER_NPPE_MEAN = {"xz": (3.54, 0.30), "xpsi": (7.79, 0.32), "zpsi": (2.80, 0.24)}

#: Fig. 5: the seed of its training set (the test set: seed + 1), task-space names, the
#: criterion ("within 2 % of the reach").
FIG5_SEED = 0
FIG5_LABEL = {"xz": "(x, z)", "xpsi": "(x, ψ)", "zpsi": "(z, ψ)"}
REACH = 2.5  # l1 + l2 + l3 of urdf/planar_3link.urdf
FIG5_CRITERION = 0.02 * REACH  # "within 2 % of the reach"
#: Left panel: the paper's r* = (1, 0) for (x, z); for the psi task spaces the target of
#: training trajectory 0 (see fig5.md). Right panel: the new target r' — the paper's
#: (-1, 2) for (x, z); with psi, psi' = pi/2 (pointing straight up), with x' = -1 / z' = 2.
FIG5_NEW_TARGET = {
    "xz": (-1.0, 2.0, NAN),
    "xpsi": (-1.0, NAN, math.pi / 2),
    "zpsi": (NAN, 2.0, math.pi / 2),
}
FIG5_PAPER_TRAIN_TARGET = {"xz": (1.0, 0.0, NAN)}


def task_index(selection: str) -> list[int]:
    from torch_constraints.systems.planar_arm import selection_rows

    rows = selection_rows(selection)
    return [i for i in range(3) if rows[:, i].abs().sum() > 0]


def rollout_targets(selection: str, train) -> torch.Tensor:
    """(2, 3) targets of Fig. 5's two rollouts: the training one (the paper's, else that of
    training trajectory 0) and the new r'; coordinates the task space does not control are NaN."""
    t_train = torch.tensor(
        FIG5_PAPER_TRAIN_TARGET.get(selection, train.r_target[0].tolist()), dtype=torch.float64
    )
    if selection not in FIG5_PAPER_TRAIN_TARGET:
        t_train[[j for j in range(3) if j not in task_index(selection)]] = NAN
    return torch.stack([t_train, torch.tensor(FIG5_NEW_TARGET[selection], dtype=torch.float64)])


def learn_fig5(
    arm: PlanarArm, selection: str, method: str, train, cache: Path | None, quick: bool = False, seed: int = 0
):
    """(model, seconds, loaded) — Fig. 5's Algorithm 2 (``learn a``) or 1 (``learn λ``), paper
    settings (``quick``: 16/8 RBFs, a smoke test of the script only); ``seed`` of
    learn_constraints. With ``cache`` (a folder) the model is loaded from it or saved there."""

    def phi(X):  # candidate rows: the task Jacobian, rows x, z, psi
        return arm.task(X)[1]

    feats = phi if method == "learn λ" else None
    path = (
        None
        if cache is None
        else cache / f"fig5_{selection}_{'lambda' if feats else 'a'}{f'_seed{seed}' if seed else ''}.pt"
    )
    if path is not None and path.is_file():  # the learning time of the run that saved it
        meta = path.with_suffix(".json")
        secs = json.loads(meta.read_text())["seconds"] if meta.is_file() else float("nan")
        return tc.load(path, features=feats), secs, True
    groups = train.traj  # validation splits hold out whole trajectories
    with Timer() as t:
        if feats is None:
            m_ns, m_a = (16, 8) if quick else (100, 50)
            model = tc.learn_constraints(
                train.X,
                train.U,
                ns_basis=m_ns,
                constraint_basis=m_a,
                centres="kmeans",
                groups=groups,
                seed=seed,
            )
        else:
            m_ns, m_l = (16, 8) if quick else (100, 16)
            model = tc.learn_constraints(
                train.X,
                train.U,
                features=phi,
                ns_basis=m_ns,
                constraint_basis=m_l,
                centres="kmeans",
                groups=groups,
                seed=seed,
            )
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        model.save(path)
        path.with_suffix(".json").write_text(json.dumps({"seconds": t.seconds}))
    return model, t.seconds, False


def learnt_policy(arm: PlanarArm, model, method: str, target: torch.Tensor, null_policy=None):
    """Fig. 5's learnt law; ``null_policy`` defaults to the true pi (the paper's replay)."""
    pi = arm.null_space_policy if null_policy is None else null_policy
    if method == "learn λ":  # form (a): b' = Lam~ K (r' - r), u = A~^+ b' + N~ pi
        return control.selection_policy(model, arm.task, target, arm.gain, pi)
    # form (b): u = (I - N~) J^+ K (r' - r) + N~ pi
    return control.projected_policy(model, arm.task, target, arm.gain, pi)


def true_policy(arm: PlanarArm, selection: str, target: torch.Tensor):
    """Fig. 5's true law ``A^+ b' + N pi``."""
    from torch_constraints.systems.planar_arm import selection_rows

    return control.selection_policy(
        selection_rows(selection), arm.task, target, arm.gain, arm.null_space_policy
    )


# ----------------------------------------------------------------- AR10 hand (§IV-C)
AR10_N_TRAJ, AR10_N_STEPS = 100, 50
AR10_M_NS, AR10_M_ROWS = 50, 50  # the paper's RBF counts for step 1 and for the rows (§IV-C)
#: The library as is, with the paper's basis sizes (``ar10.py``).
AR10_DEFAULT = dict(ns_basis=AR10_M_NS, constraint_basis=AR10_M_ROWS, centres="kmeans")
#: Generalisation rollouts: gain (the middle of the training range), steps (2x the training
#: length, so that the middle finger, at 5 % per step, settles too), the 2 mm criterion.
AR10_GAIN_NEW, AR10_ROLL_STEPS, AR10_CRIT = 2.0, 100, 2e-3


def batched_projection(model, B: int):
    """``x (B * T, 4) -> N~ (B * T, 4, 4)``: trial ``b``'s AR10 model on its block of ``T`` states."""

    def fn(x: torch.Tensor) -> torch.Tensor:
        return model.projection(x.reshape(B, -1, 4)).reshape(-1, 4, 4)

    return fn


def rollouts(hand: AR10Hand, projection, q0: torch.Tensor, button: torch.Tensor) -> torch.Tensor:
    """(T, AR10_ROLL_STEPS + 1, 4): form (b) towards ``button`` (thumb tip; the middle tip is free)."""
    target = torch.cat([button, torch.full((3,), NAN, dtype=button.dtype)])
    pol = control.projected_policy(projection, hand.task, target, AR10_GAIN_NEW, hand.null_space_policy)
    return control.rollout(q0, pol, AR10_ROLL_STEPS, hand.dt)


def tips(hand: AR10Hand, traj: torch.Tensor) -> torch.Tensor:
    """(T, n, 6) AR10 tip positions (thumb, middle) along trajectories ``(T, n, 4)``."""
    return hand.chain.position(traj.reshape(-1, 4)).reshape(*traj.shape[:2], 6)
