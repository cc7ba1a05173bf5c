"""Beyond the paper: the rank and the null space on general data, library defaults.

Cases (issue 21): constant constraints with null spaces of dimension 1 to 5 (``P = Q``,
``b = 0.1 (r* − A x)``, targets per point or per trajectory; :func:`~torch_constraints.systems.
synthetic.constant_constraint`), the 2-D curve normal with a task motion a tenth of the
null-space motion (:func:`~torch_constraints.systems.synthetic.curve_normal`), the planar arm
with a one-dimensional task (only x of the end effector, a 2-D null space) by Algorithms 1 and 2,
and mixed units (Table I's state-dependent toy with one state column in millimetres). Every fit
is the whole pipeline (step 1 included, no true ``u_ns`` handed in); the trials of a case are
one batched call. Writes ``experiments/results/general.md``; with ``--lengths`` instead the
3-D nonlinear case per trajectory against the roll-out length at the same 600 points
(``general_lengths.md``: where the data decide it, and whether the library says so where not).

    python experiments/general.py [--trials 10] [--cases NAME ...] [--lengths]
"""

from __future__ import annotations

import argparse

import torch
from _common import Timer, g, machine, parse_args, state_dependent_data, warm_up, write

import torch_constraints as tc
from torch_constraints.systems import synthetic
from torch_constraints.systems.planar_arm import PlanarArm

N_POINTS = 600  # per constant-constraint data set
#: constant cases: name -> (Q, S, null-space policy)
CONSTANT = {
    "3-D rank 1, linear π": (3, 1, "linear"),
    "3-D rank 1, nonlinear π": (3, 1, "nonlinear"),
    "4-D rank 2": (4, 2, "linear"),
    "7-D rank 3": (7, 3, "linear"),
    "7-D rank 5": (7, 5, "linear"),
    "10-D rank 5": (10, 5, "linear"),
}


def stack(sets):
    return {k: torch.stack([getattr(d, k) for d in sets]) for k in ("X", "U", "N", "pi")}


def constant_case(Q: int, S: int, policy: str, per: str, trials: int, steps: int = 10):
    """Trial i: system seed i, training seed i, test seed 1000 + i; per trajectory,
    ``N_POINTS // steps`` roll-outs of ``steps`` steps."""
    kw = dict(policy=policy, per=per, steps=steps)
    tr = [synthetic.constant_constraint(Q, S, N_POINTS, system_seed=i, seed=i, **kw) for i in range(trials)]
    te = [
        synthetic.constant_constraint(Q, S, N_POINTS, system_seed=i, seed=1000 + i, **kw)
        for i in range(trials)
    ]
    groups = tr[0].traj if per == "trajectory" else None
    return stack(tr), stack(te), S, dict(groups=groups)


def curve_case(trials: int):
    tr = [synthetic.curve_normal(400, seed=i) for i in range(trials)]
    te = [synthetic.curve_normal(400, seed=1000 + i) for i in range(trials)]
    return stack(tr), stack(te), 1, {}


def arm_case(algorithm: int, trials: int):
    """Table II's setting (50 × 50 steps, seeds 2i, 2i + 1), the selection ``"x"``."""
    arm = PlanarArm()
    tr = [arm.generate("x", 50, 50, seed=2 * i) for i in range(trials)]
    te = [arm.generate("x", 50, 50, seed=2 * i + 1) for i in range(trials)]
    kw = dict(groups=tr[0].traj, ns_basis=100, constraint_basis=50, centres="kmeans")
    if algorithm == 1:
        kw.update(features=lambda q: arm.task(q)[1], constraint_basis=16)
    return stack(tr), stack(te), 1, kw


def fit(train, test, true_rank: int, options: dict):
    with Timer() as t:
        model = tc.learn_constraints(train["X"], train["U"], **options)
    e = tc.nppe(test["N"], model.projection(test["X"]), test["pi"], test["U"])
    return model.ranks, e, t.seconds, model.train_info


def row(name: str, true_rank: int, ranks, e, seconds: float, info) -> str:
    B = len(ranks)
    hist = ", ".join(f"{r}: {int((ranks == r).sum())}" for r in ranks.unique().tolist())
    ok = float((ranks == true_rank).double().mean())
    amb = int(info.ambiguous.sum()) if info.ambiguous is not None else 0
    closed = int(info.closed_form.sum()) if info.closed_form is not None else 0
    held = int(info.heldout.sum()) if info.heldout is not None else 0
    return (
        f"| {name} | {true_rank} | {hist} | {100 * ok:.0f}% | {g(e.mean())} | {g(e.median())} | {amb} "
        f"| {closed} | {held} | {seconds / B:.2f} |"
    )


def cases(trials: int):
    for name, (Q, S, policy) in CONSTANT.items():
        for per in ("point", "trajectory"):
            yield (
                f"{name}, r* per {per}",
                lambda Q=Q, S=S, p=policy, per=per: constant_case(Q, S, p, per, trials),
            )
    yield "curve normal, task 1/10 of null-space motion", lambda: curve_case(trials)
    yield "planar arm, task x (S = 1), Alg. 2", lambda: arm_case(2, trials)
    yield "planar arm, task x (S = 1), Alg. 1", lambda: arm_case(1, trials)


def mixed_units(trials: int) -> list[str]:
    """Table I's state-dependent toy (``_common.state_dependent_data``), once as given and
    once with state column 1 in millimetres (× 1000)."""
    train, test = state_dependent_data()
    train, test = train[:trials], test[:trials]
    out = []
    for label, k in (("as given", 1.0), ("x₁ × 1000", 1000.0)):
        s = torch.tensor([k, 1.0], dtype=train.X.dtype)
        tr = {"X": train.X * s, "U": train.U}
        te = {"X": test.X * s, "U": test.U, "N": test.N, "pi": test.pi}
        ranks, e, sec, info = fit(tr, te, 1, {})
        out.append(row(f"state-dependent toy, {label}", 1, ranks, e, sec, info))
    return out


#: roll-out lengths of the --lengths table (10: the main table's)
LENGTHS = (10, 20, 30, 40, 50, 100)


def lengths(trials: int, header: list[str]) -> None:
    """``general_lengths.md``: 3-D rank 1, nonlinear π, targets per trajectory, 600 points in
    roll-outs of each length of :data:`LENGTHS`."""
    lines = [
        "# General data — the 3-D nonlinear case against the roll-out length",
        "",
        "3-D rank 1, nonlinear π, r* per trajectory (the case of `general.md` that the data do "
        f"not always decide), {N_POINTS} points as `N_POINTS // steps` roll-outs of `steps` "
        "Euler steps; otherwise as `general.md`. A wrong rank that is not flagged ambiguous "
        "is the failure that matters: the library answers without saying the data do not decide. "
        + header[0],
        "",
        *header[1:],
    ]
    for steps in LENGTHS:
        train, test, true_rank, options = constant_case(3, 1, "nonlinear", "trajectory", trials, steps)
        ranks, e, sec, info = fit(train, test, true_rank, options)
        lines.append(row(f"{N_POINTS // steps} roll-outs × {steps} steps", true_rank, ranks, e, sec, info))
        silent = int(((ranks != true_rank) & ~info.ambiguous).sum())
        lines[-1] += f" {silent} |"
        print(lines[-1], flush=True)
    write("general_lengths.md", "\n".join(lines) + "\n")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--cases", nargs="+", default=None, help="only cases whose name contains one of these")
    ap.add_argument("--skip", nargs="+", default=(), help="leave out cases whose name contains one of these")
    ap.add_argument("--lengths", action="store_true", help="the roll-out length table instead")
    args = parse_args(ap, argv, threads=2)
    cmd = "".join(f" --{k} {' '.join(v)}" for k, v in (("cases", args.cases), ("skip", args.skip)) if v)
    if args.trials != 10:
        cmd += f" --trials {args.trials}"
    warm_up()
    if args.lengths:
        cols = "| roll-outs | true rank | ranks (count) | correct | NPPE mean | NPPE median | ambiguous "
        cols += "| closed form | held-out rows | s / fit | wrong, not flagged |"
        made = f"Made by `python experiments/general.py --lengths` ({machine()})."
        lengths(args.trials, [made, cols, "|---" * 11 + "|"])
        return
    lines = [
        "# General data — null spaces of any dimension, small task motions, mixed units",
        "",
        '`tc.learn_constraints(X, U)` with the defaults (`method="joint"`; plus the data\'s '
        f"`groups` for trajectory data and Table II's basis sizes for the arm); the whole "
        f"pipeline, no true u_ns handed in. "
        f"{args.trials} trials per case, one batched call per case; NPPE (eq. 14) on a test set "
        f'of the same system (absolute, not ×10⁻²); "ambiguous": problems the library warned '
        f'about (`train_info.ambiguous`); "closed form": problems whose fit the constant closed '
        f"form made (`train_info.closed_form`; Alg. 1: the candidate-row subset reading); "
        f'"held-out rows": problems whose state-dependent rows and rank the held-out eq. (10) '
        f"reading made (`train_info.heldout`); the rest are the paper's steps. Made by "
        f"`python experiments/general.py{cmd}` ({machine()}).",
        "",
        "| case | true rank | ranks (count) | correct | NPPE mean | NPPE median | ambiguous | closed form "
        "| held-out rows | s / fit |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, make in cases(args.trials):
        if (args.cases and not any(c in name for c in args.cases)) or any(c in name for c in args.skip):
            continue
        train, test, true_rank, options = make()
        ranks, e, sec, info = fit(train, test, true_rank, options)
        lines.append(row(name, true_rank, ranks, e, sec, info))
        print(lines[-1], flush=True)
        write("general.md", "\n".join(lines) + "\n")  # after every case: long runs keep their rows
    if not args.cases or any(c in "mixed units" for c in args.cases):
        rows = mixed_units(args.trials)
        print("\n".join(rows), flush=True)
        lines += rows
    write("general.md", "\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
