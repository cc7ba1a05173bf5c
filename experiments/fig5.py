"""Fig. 5 of the paper (§IV-B): the planar three-link arm under the true and the learnt task
constraints, for a training task policy (left) and a new, unseen target r' (right).

For each task space (x,z), (x,psi), (z,psi) one training set (50 trajectories x 50 steps,
seed 0) is generated and two models are learnt from it: "learn a" (Algorithm 2, RBF rows)
and "learn lambda" (Algorithm 1, a selection of the rows of the task Jacobian). Rollouts
under the learnt constraints use :mod:`torch_constraints.control` — form (b) for Algorithm 2
models, form (a) for Algorithm 1 — and are compared with the true ``A^+ b' + N pi``. "learn a"
is also replayed as a seed ensemble (:class:`torch_constraints.ConstraintEnsemble` of six
seeds, blue in the figure): single Algorithm 2 fits scatter widely off the training states.

Writes ``experiments/results/fig5.png`` and ``experiments/results/fig5.md``.

    python experiments/fig5.py [--steps 50] [--cache DIR]
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import torch  # noqa: E402
from _common import (  # noqa: E402
    ARM_N_STEPS,
    ARM_N_TRAJ,
    FIG5_CRITERION,
    FIG5_LABEL,
    FIG5_SEED,
    REACH,
    Timer,
    evaluate,
    g,
    learn_fig5,
    learnt_policy,
    machine,
    parse_args,
    result_path,
    rollout_targets,
    task_index,
    true_policy,
    warm_up,
    write,
)

import torch_constraints as tc  # noqa: E402
from torch_constraints import control  # noqa: E402
from torch_constraints.ensemble import ConstraintEnsemble  # noqa: E402
from torch_constraints.kinematics import KinematicChain  # noqa: E402
from torch_constraints.systems.planar_arm import DEFAULT_URDF, PAPER_SELECTIONS, PlanarArm  # noqa: E402

CRITERION_PI = 0.03 * REACH  # learnt pi too: "within 3 % of the reach" of the true-everything rollout
POLICY_BASIS = 16  # RBFs of the learnt null-space policy (k-means centres)
METHODS = ("learn a", "learn λ")
ENSEMBLE = 6  # seeds of the "learn a" ensemble (torch_constraints.ConstraintEnsemble)
ENS = f"learn a, {ENSEMBLE} seeds"


def replay(ctx: dict, method: str, form: str, policy, rows: list, checks: list):
    """Roll ``policy`` out from the start states; append the table rows and checks of both
    task policies; return the link points and the end-effector distances to the true rollout."""
    arm = ctx["arm"]
    traj = control.rollout(ctx["start"], policy, ctx["steps"], ctx["dt"])
    pts = joint_points(ctx["chain"], traj)
    r = arm.task(traj.reshape(-1, 3))[0].reshape(2, -1, 3)
    d = distances(ctx["pts_true"][..., -1, :], pts[..., -1, :])
    dq = (ctx["traj_true"][:, -1] - traj[:, -1]).norm(dim=-1)
    sel, idx, tsel = ctx["sel"], ctx["idx"], ctx["tsel"]
    for j, which in enumerate(("training r*", "new r′")):
        goal_t = (ctx["r_true"][j, -1, idx] - tsel[j]).norm()
        goal_l = (r[j, -1, idx] - tsel[j]).norm()
        ok = "✓" if d["max"][j] <= FIG5_CRITERION else "✗"
        checks.append((sel, method, form, which, float(d["max"][j]), float(d["final"][j])))
        rows.append(
            f"| {FIG5_LABEL[sel]} | {method} | ({form}) | {which} | {d['final'][j]:.4f} | "
            f"{d['mean'][j]:.4f} | {d['max'][j]:.4f} {ok} | {goal_t:.2e} | {goal_l:.2e} | "
            f"{dq[j]:.3f} |"
        )
        print(
            f"  {method} form ({form}) {which}: EE distance final {d['final'][j]:.4f}, "
            f"mean {d['mean'][j]:.4f}, max {d['max'][j]:.4f}; "
            f"|r_sel - target| true {goal_t:.2e}, learnt {goal_l:.2e}",
            flush=True,
        )
    return pts, d


def joint_points(chain: KinematicChain, traj: torch.Tensor) -> torch.Tensor:
    """(T, n+1, 4, 2) planar (x, z) of the shoulder (link1 frame, at the base), elbow (link2),
    wrist (link3) and end effector, from the URDF chain's link frames."""
    T, n1, _ = traj.shape
    p = chain.transforms(traj.reshape(-1, 3))[..., :3, 3][..., [0, 2]]  # (M, 4, 2)
    return p.reshape(T, n1, 4, 2)


def distances(p_true: torch.Tensor, p_learnt: torch.Tensor) -> dict[str, torch.Tensor]:
    d = (p_true - p_learnt).norm(dim=-1)  # (T, n+1)
    return {"final": d[:, -1], "mean": d.mean(1), "max": d.max(1).values}


def draw_target(ax, selection: str, target: torch.Tensor, color="tab:green") -> None:
    x, z, psi = (float(v) for v in target)
    if selection == "xz":
        ax.plot([x], [z], marker="*", ms=12, color=color, zorder=5)
        return
    if selection == "xpsi":
        ax.axvline(x, color=color, ls=":", lw=1)
    else:
        ax.axhline(z, color=color, ls=":", lw=1)
    ax.text(0.02, 0.02, f"ψ* = {math.degrees(psi):.0f}°", transform=ax.transAxes, color=color, fontsize=8)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=50, help="rollout steps (default 50, as in training)")
    ap.add_argument("--cache", type=Path, default=None, help="save/load the learnt models here")
    ap.add_argument("--quick", action="store_true", help="smoke test: few RBFs, results not the paper's")
    args = parse_args(ap, argv, threads=1)
    args.learn_seconds, args.loaded = 0.0, False
    torch.set_printoptions(precision=4)
    arm = PlanarArm()
    args.gain, args.dt = arm.gain, arm.dt
    chain = KinematicChain(DEFAULT_URDF, ["link1", "link2", "link3", "end_effector"])
    warm_up()

    rows, notes, learn_rows, checks, ranks, pi_rows, pi_checks = [], [], [], [], [], [], []
    member_rows, spreads = [], []
    fig, axes = plt.subplots(3, 4, figsize=(16, 12))
    with Timer() as total:
        for i, sel in enumerate(PAPER_SELECTIONS):
            idx = task_index(sel)
            train = arm.generate(sel, ARM_N_TRAJ, ARM_N_STEPS, seed=FIG5_SEED)
            test = arm.generate(sel, ARM_N_TRAJ, ARM_N_STEPS, seed=FIG5_SEED + 1)
            q0 = train.q_traj[0, 0]
            targets = rollout_targets(sel, train)
            train_target = targets[0]
            start = q0.expand(2, 3)  # row 0: training policy (left), row 1: new target (right)
            traj_true = control.rollout(start, true_policy(arm, sel, targets), args.steps, arm.dt)
            pts_true = joint_points(chain, traj_true)
            r_true = arm.task(traj_true.reshape(-1, 3))[0].reshape(2, -1, 3)
            tsel = targets[:, idx]
            notes.append(
                f"{FIG5_LABEL[sel]}: start q0 = {[round(math.degrees(v), 2) for v in q0.tolist()]}°; "
                f"training target {fmt_target(train_target, idx)}, new target {fmt_target(targets[1], idx)}"
            )
            ctx = dict(sel=sel, start=start, steps=args.steps, dt=arm.dt, chain=chain, pts_true=pts_true,
                       traj_true=traj_true, r_true=r_true, idx=idx, tsel=tsel, arm=arm)  # fmt: skip
            panels = {}
            for method in METHODS:
                print(f"[{sel}] {method}: learning (or loading from --cache) ...", flush=True)
                model, secs, loaded = learn_fig5(arm, sel, method, train, args.cache, args.quick)
                if method == "learn a":
                    model_a = model
                args.learn_seconds += secs
                args.loaded = args.loaded or loaded
                errs = evaluate(model, test)
                rank_ok = model.rank == 2
                ranks.append((sel, method, model.rank))
                msg = f"[{sel}] {method}: rank {model.rank}{'' if rank_ok else ' (WRONG, true 2)'}"
                print(msg + f", learnt in {secs:.1f} s" + (" (cached model)" if loaded else ""), flush=True)
                learn_rows.append(
                    f"| {FIG5_LABEL[sel]} | {method} | {model.rank}{'' if rank_ok else ' ✗ (true 2)'} | "
                    f"{secs:.1f} | {g(errs['NPPE'].mean() * 100)} | "
                    f"{g(errs['NPOE'].mean() * 100)} | {g(errs['NNCE'].mean() * 100)} |"
                )
                # Whole behaviour from data: the null-space policy learnt too (u~_ns, N~ -> pi~).
                model.fit_policy(train.X, policy="rbf", policy_basis=POLICY_BASIS, centres="kmeans")
                ev = tc.evaluate(model, test.X, test.U, N=test.N, pi=test.pi)
                traj_pi = control.rollout(
                    start, learnt_policy(arm, model, method, targets, model.policy), args.steps, arm.dt
                )
                d_pi = distances(pts_true[..., -1, :], joint_points(chain, traj_pi)[..., -1, :])
                for j, which in enumerate(("training r*", "new r′")):
                    ok = "✓" if d_pi["final"][j] <= CRITERION_PI else "✗"
                    pi_checks.append((sel, method, which, float(d_pi["final"][j])))
                    pi_rows.append(
                        f"| {FIG5_LABEL[sel]} | {method} | {which} | {d_pi['final'][j]:.4f} {ok} | "
                        f"{d_pi['mean'][j]:.4f} | {d_pi['max'][j]:.4f} | {g(ev['NCPE'] * 100)} | "
                        f"{g(ev['NUPE'] * 100)} |"
                    )
                    print(f"  learnt pi, {which}: EE distance final {d_pi['final'][j]:.4f}", flush=True)
                forms = [("a" if method == "learn λ" else "b", learnt_policy(arm, model, method, targets))]
                if method == "learn λ":  # form (b) also serves Algorithm 1 models: reported too
                    forms.append(
                        (
                            "b",
                            control.projected_policy(
                                model, arm.task, targets, arm.gain, arm.null_space_policy
                            ),
                        )
                    )
                for form, pol in forms:
                    pts, d = replay(ctx, method, form, pol, rows, checks)
                    if form == forms[0][0]:
                        panels[method] = (form, pts, d)
            # "learn a" again as a seed ensemble: member 0 is the model above (seed 0)
            members = [model_a] + [
                learn_fig5(arm, sel, "learn a", train, args.cache, args.quick, seed=s)[0]
                for s in range(1, ENSEMBLE)
            ]
            ens = ConstraintEnsemble(members)
            errs = evaluate(ens, test)
            learn_rows.append(
                f"| {FIG5_LABEL[sel]} | {ENS} | {ens.rank} | (the {ENSEMBLE} members') | "
                f"{g(errs['NPPE'].mean() * 100)} | {g(errs['NPOE'].mean() * 100)} | "
                f"{g(errs['NNCE'].mean() * 100)} |"
            )
            ranks.append((sel, ENS, ens.rank))
            pol = control.projected_policy(ens, arm.task, targets, arm.gain, arm.null_space_policy)
            pts_e, d_e = replay(ctx, ENS, "b", pol, rows, checks)
            for s, m in enumerate(members):  # each member alone, for the spread of single fits
                p_m = control.projected_policy(m, arm.task, targets, arm.gain, arm.null_space_policy)
                tm = control.rollout(start, p_m, args.steps, arm.dt)
                dm = distances(pts_true[..., -1, :], joint_points(chain, tm)[..., -1, :])
                member_rows.append((sel, s, m.rank, dm))
            spread = ens.spread(traj_true[1])
            spreads.append((sel, float(spread.max()), float(spread[-1])))
            for k, method in enumerate(METHODS):
                form, pts, d = panels[method]
                extra = (pts_e, d_e) if method == "learn a" else None
                for j in range(2):
                    ax = axes[i, 2 * k + j]
                    plot_panel(
                        ax, pts_true[j], pts[j], sel, targets[j], None if extra is None else extra[0][j]
                    )
                    kind = "training policy b" if j == 0 else "new policy b′"
                    title = (
                        f"{FIG5_LABEL[sel]}, {method} (form {form}), {kind}\n"
                        f"EE distance final {d['final'][j]:.3f}"
                    )
                    if extra is not None:
                        title += f"; {ENSEMBLE}-seed ensemble (blue) {extra[1]['final'][j]:.3f}"
                    else:
                        title += f", mean {d['mean'][j]:.3f}"
                    ax.set_title(title, fontsize=9)
    fig.suptitle(
        f"Fig. 5: true A (black) vs learnt Ã (red; blue: {ENSEMBLE}-seed ensemble of learn a), "
        f"{args.steps} steps from the same start; "
        "grey: start posture", fontsize=11
    )  # fmt: skip
    fig.tight_layout()
    png = result_path("fig5.png")
    fig.savefig(png, dpi=110)
    print(f"wrote {png} ({total.seconds:.1f} s)")
    pi_bad = [f"{FIG5_LABEL[c[0]]} {c[1]} {c[2]} ({c[3]:.3f})" for c in pi_checks if c[3] > CRITERION_PI]
    pi_summary = (
        f"* learnt π̃ as well: {len(pi_checks) - len(pi_bad)}/{len(pi_checks)} rollouts end within "
        f"{CRITERION_PI:.3f} (3 % of the reach) of the true-everything rollout"
        + (f"; outside: {', '.join(pi_bad)}" if pi_bad else "")
    )
    print(pi_summary)
    text = report(args, rows, notes, learn_rows, total.seconds, summary(checks, ranks) + "\n" + pi_summary)
    write("fig5.md", text + ensemble_section(member_rows, spreads) + policy_section(pi_rows))


def ensemble_section(member_rows, spreads) -> str:
    """The "learn a" fits of the ensemble one by one, and their disagreement on the r′ path."""
    table = []
    for sel, s, rank, d in member_rows:
        ok = ["✓" if d["final"][j] <= FIG5_CRITERION else "✗" for j in range(2)]
        table.append(
            f"| {FIG5_LABEL[sel]} | {s} | {rank} | {d['final'][0]:.3f} {ok[0]} | "
            f"{d['final'][1]:.3f} {ok[1]} | {d['max'][1]:.3f} |"
        )
    passed = {
        sel: sum(d["final"][1] <= FIG5_CRITERION for s_, _s, _r, d in member_rows if s_ == sel)
        for sel in PAPER_SELECTIONS
    }
    spread_md = "; ".join(f"{FIG5_LABEL[s]} max {mx:.3f}, at the end {end:.3f}" for s, mx, end in spreads)
    return f"""
## Algorithm 2 as a seed ensemble

A single "learn a" fit is one draw from a wide distribution off the training states: the same
data and options with another `seed` (k-means centres, restarts, validation split) replay r′
anywhere between a pass and a miss by ten times the criterion (table below; the fits agree
on the training data, `fig5_sensitivity.md`). `tc.learn_ensemble(X, U, members={ENSEMBLE}, ...)`
learns the model with seeds 0…{ENSEMBLE - 1} (seed 0: the "learn a" model above) and
`tc.ConstraintEnsemble` replays through the rank-1 projector nearest the members' mean
projection (rows "{ENS}" above, form (b)). Members that pass r′ (final distance): {
        ", ".join(f"{FIG5_LABEL[s]} {passed[s]}/{ENSEMBLE}" for s in PAPER_SELECTIONS)
    }.

| task space | seed | rank | r* final | r′ final | r′ max |
|---|---|---|---|---|---|
{chr(10).join(table)}

The members' disagreement `ensemble.spread(q)` (mean ‖N_k − N‖_F/√2, about the sine of the
angle between null directions) along the true r′ path: {spread_md}.
"""


def policy_section(pi_rows) -> str:
    return f"""
## Whole behaviour from data: learnt Ã, Ñ *and* π̃

The rollouts above reuse the true null-space policy π = −q, as the paper does. Here π̃ is learnt
too, from the same training data, by `model.fit_policy(X, policy="rbf", policy_basis={POLICY_BASIS},
centres="kmeans")` — `min Σ‖ũ_ns − Ñ π̃‖²` + ridge, through the learnt Ñ and ũ_ns — and the
rollout `u = Ã⁺b′ + Ñπ̃` (form (a), learn λ) or `(I − Ñ)J⁺K(r′ − r) + Ñπ̃` (form (b), learn a)
uses nothing but what was learnt. Distances: end effector, to the *true-everything* rollout;
✓ when the final distance is within 3 % of the reach ({CRITERION_PI:.3f}). NCPE/NUPE (×10⁻², test set;
`tc.ncpe`, `tc.nupe`, normalised by the variance of π): NUPE includes the part of π along the
constraint that no data reveal.

| task space | method | task policy | final | mean | max | NCPE | NUPE |
|---|---|---|---|---|---|---|---|
{chr(10).join(pi_rows)}
"""


def fmt_target(t: torch.Tensor, idx: list[int]) -> str:
    names = ("x", "z", "ψ")
    return "(" + ", ".join(f"{names[i]}={float(t[i]):.3g}" for i in idx) + ")"


def plot_panel(
    ax, pts_true: torch.Tensor, pts: torch.Tensor, sel: str, target: torch.Tensor, extra=None
) -> None:
    """Arm postures (start grey, final black/red; ``extra``, a second learnt rollout, blue) and
    end-effector paths."""
    a0 = pts_true[0]
    ax.plot(a0[:, 0], a0[:, 1], "-o", color="0.65", lw=3, ms=4)
    paths = [(pts_true, "k", "-"), (pts, "tab:red", "--")] + (
        [] if extra is None else [(extra, "tab:blue", ":")]
    )
    for P, color, ls in paths:
        ax.plot(P[::5, -1, 0], P[::5, -1, 1], ".", color=color, ms=3)
        ax.plot(P[:, -1, 0], P[:, -1, 1], ls, color=color, lw=1.5)
        fin = P[-1]
        ax.plot(fin[:, 0], fin[:, 1], ls + "o", color=color, lw=2, ms=3, alpha=0.8)
    draw_target(ax, sel, target)
    ax.set_aspect("equal")
    ax.set_xlim(-2.6, 2.6)
    ax.set_ylim(-1.2, 2.7)
    ax.grid(True, alpha=0.3)
    ax.set_xlabel("x")
    ax.set_ylabel("z")


def summary(checks, ranks) -> str:
    """Bullet lines: rollouts within the 2 % criterion per method and form; wrong ranks."""
    out = []
    for method in (*METHODS, ENS):
        for form in ("a", "b"):
            mine = [c for c in checks if c[1] == method and c[2] == form]
            if not mine:
                continue
            bad = [f"{FIG5_LABEL[c[0]]} {c[3]} (max {c[4]:.3f})" for c in mine if c[4] > FIG5_CRITERION]
            end = sum(c[5] <= FIG5_CRITERION for c in mine)
            line = (
                f"{method}, form ({form}): {end}/{len(mine)} rollouts end within {FIG5_CRITERION:.3f}, "
                f"{len(mine) - len(bad)}/{len(mine)} stay within it all the way"
            )
            out.append(line + (f"; outside: {', '.join(bad)}" if bad else ""))
    wrong = [f"{FIG5_LABEL[s]} {m} (rank {r})" for s, m, r in ranks if r != 2]
    out.append("wrong ranks: " + (", ".join(wrong) if wrong else "none (all models have rank 2)"))
    print("\n".join(out))
    return "\n".join(f"* {line}" for line in out)


def report(args, rows, notes, learn_rows, seconds, summary_md) -> str:
    notes_md = "\n".join(f"* {n}" for n in notes)
    cached = ""
    if args.loaded:
        cached = (
            f"; with `--cache`, models learnt earlier were loaded, the learning times above are"
            f" those of the run that learnt them (total {args.learn_seconds:.0f} s)"
        )
    arm_gain, arm_dt = args.gain, args.dt
    return f"""# Fig. 5 — planar three-link arm: true vs learnt constraints, old and new task policy

![fig5](fig5.png)

Columns of the figure: "learn a" (Algorithm 2) for the training policy and the new target,
then "learn λ" (Algorithm 1) likewise; rows: task spaces (x, z), (x, ψ), (z, ψ). Black: true
constraint, `A⁺b′ + Nπ` with `A = ΛJ`, `b′ = ΛK(r′ − r)`; red: learnt constraint (one model);
blue, in the "learn a" panels: the {ENSEMBLE}-seed ensemble of "learn a" (see below); grey: the
start posture; the arm's links are drawn from the URDF chain's link frames (link1…end_effector).

Setup (paper §IV-B): one training set per task space, {ARM_N_TRAJ} trajectories × {ARM_N_STEPS}
steps, seed {FIG5_SEED} (`PlanarArm.generate`); NPPE/NPOE/NNCE below on a second set (seed {FIG5_SEED + 1}).
"learn a": `tc.learn_constraints(X, U, ns_basis=100, constraint_basis=50, centres="kmeans", groups=traj)`;
"learn λ": `tc.learn_constraints(X, U, features=phi, ns_basis=100, constraint_basis=16, centres="kmeans",
groups=traj)` with `phi(X) = arm.task(X)[1]` (rows x, z, ψ of the task Jacobian) and `traj` the
trajectory index of every sample (validation holds out whole trajectories). Gain K = {arm_gain},
dt = {arm_dt}, null-space
policy π = −q (comfort posture q* = 0), the same as in training; rollouts of {args.steps} Euler steps
(the training trajectories' length) from the start state of training trajectory 0.
Learnt rollouts: **form (b)** `u = (I − Ñ) J⁺K(r′ − r) + Ñπ` for "learn a" and its ensemble
(its Ã has no task coordinates); **form (a)** `u = Ã⁺ Λ̃K(r′ − r) + Ñπ`, `Ã = Λ̃J`, for "learn λ" (form (b) is
also reported for it: with `Ã = Λ̃J` and `J` invertible, `(I − Ñ)J⁺ = Ã⁺Λ̃`, so the two forms are
the same law and their rows below coincide). Both from `torch_constraints.control`.

Targets (only the controlled coordinates matter; the free one is not controlled):
{notes_md}

The left (training) targets: the paper's r* = (1, 0) for (x, z); for (x, ψ) and (z, ψ) the target
of training trajectory 0 (the paper gives only the (x, z) one). The new targets r′: the paper's
(−1, 2) for (x, z); for the ψ task spaces ψ′ = π/2 (tip pointing straight up) with x′ = −1 resp.
z′ = 2 — the paper gives r′ = (−1, 2)ᵀ for 2-D task coordinates only.

## Summary

{summary_md}

## End-effector distance between the true and learnt rollouts

Arm reach {REACH} (links 1, 1, 0.5): the 2 % criterion is {FIG5_CRITERION:.3f}; the issue asks for the
*final* distance; ✓/✗ compares the stricter *max* distance over the path with it. The two
columns after it: distance of the controlled coordinates from the target at the end (true,
learnt), in task units (ψ in rad); last: the joint-space distance (rad) between the two final
postures (the null-space motion, which the figure's final postures show).

| task space | method | form | task policy | final | mean | max | true ‖r−r*‖ | learnt ‖r−r*‖ | final ‖Δq‖ |
|---|---|---|---|---|---|---|---|---|---|
{chr(10).join(rows)}

## Learnt models

Rank (true 2), learning time (CPU), and test errors ×10⁻² (eq. 14–16) on the test set of
50 × 50 points, of this one model per row (the paper's Table II: mean ± s.d. over 50 trials).
NNCE is the error of step 1 (ũ_ns, shared by both methods of a task space); rows use the
library's default `row_model="auto"` (a constant or an RBF row, chosen per held-out eq. 10).

| task space | method | rank | learn time (s) | NPPE | NPOE | NNCE |
|---|---|---|---|---|---|---|
{chr(10).join(learn_rows)}

Made by `python experiments/fig5.py --steps {args.steps}{" --quick" if args.quick else ""}` in
{seconds:.1f} s ({machine()}){cached}.
"""


if __name__ == "__main__":
    main()
