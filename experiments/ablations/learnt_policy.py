"""From data alone: the learnt null-space policy π̃ and the closed-form constant constraint.

(1) Toy (§IV-A data, 50 trials per policy): steps 1–3 and then π̃ by
``learn_constraints(..., policy="rbf")`` (min Σ‖ũ_ns − Ñπ̃‖², see torch_constraints.policy):
NCPE and NUPE on test data. (2) The state-independent fast path (``state_dependent=False``,
closed-form Alg. 2 rows) against the default row search on the same step-1 estimate (Table I
data): NPPE and seconds. (3) AR10 hand (§IV-C, as experiments/ar10.py, fewer trials): the thumb
replayed to the other button with π̃ learnt too, against the true-everything rollout.
Writes ``experiments/results/learnt_policy.md``.

    python experiments/ablations/learnt_policy.py [--trials 50] [--ar10-trials 3]
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import torch

import torch_constraints as tc
from torch_constraints import control
from torch_constraints.objectives import eq6_residual
from torch_constraints.systems import toy

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # experiments/: the shared _common.py
from _common import (  # noqa: E402
    AR10_CRIT,
    AR10_GAIN_NEW,
    AR10_M_NS,
    AR10_M_ROWS,
    AR10_N_STEPS,
    AR10_N_TRAJ,
    AR10_ROLL_STEPS,
    Batch,
    Timer,
    batched_projection,
    fmt,
    learn_paper,
    machine,
    parse_args,
    rollouts,
    tips,
    warm_up,
    write,
)

# AR10 step 1 as experiments/ar10.py ran it when results/learnt_policy.md was made (restarts of
# a wide-width step 1, the exact fit of largest energy kept; ar10.py now uses the defaults).
AR10_ALL = dict(select_points=None)
AR10_STEP1 = dict(ns_basis=AR10_M_NS, centres="kmeans", ns_width=2.8, select_iter=100, **AR10_ALL)
AR10_ROWS = dict(constraint_basis=AR10_M_ROWS, centres="kmeans", **AR10_ALL)
#: Exact eq. (6) fits: relative cost within 10x of the best restart's, or below this.
AR10_EQ6_EXACT = 1e-8


def relative_eq6(U_ns: torch.Tensor, U: torch.Tensor) -> torch.Tensor:
    """Eq. (6) of ``U_ns (B, N, Q)`` over ``sum ||u||^2``, per problem."""
    return eq6_residual(U_ns, U, 1e-12).square().sum(-1) / U.square().sum((-1, -2))


def step1_restarts(train: Batch, groups, restarts: int):
    """AR10 step 1 (``AR10_STEP1``) with seeds ``0..restarts-1``; per problem the exact fit
    (eq. 6 within 10x of the best, or < AR10_EQ6_EXACT) of largest energy ``sum ||u~_ns||^2``.
    Returns the chosen ``u~_ns`` at the training points, a function giving it at other points,
    the chosen seeds and all fits' (energy, eq6) for the report."""
    models, fits = [], []
    for seed in range(restarts):
        m = learn_paper(train.X, train.U, max_rank=0, groups=groups, seed=seed, **AR10_STEP1)
        models.append(m)
        fits.append(m.null_space_component(train.X))
    F = torch.stack(fits)  # (K, B, N, Q)
    cost = torch.stack([relative_eq6(f, train.U) for f in fits])  # (K, B)
    energy = F.square().sum((-1, -2)) / train.U.square().sum((-1, -2))
    exact = cost <= torch.clamp(10 * cost.min(0).values, min=AR10_EQ6_EXACT)
    choice = torch.where(exact, energy, -math.inf).argmax(0)  # (B,)
    ar = torch.arange(F.shape[1])

    def predict(X: torch.Tensor) -> torch.Tensor:
        return torch.stack([m.null_space_component(X) for m in models])[choice, ar]

    return F[choice, ar], predict, choice, energy, cost


def toy_policies(trials: int) -> list[str]:
    rows = []
    for i, pol in enumerate(toy.POLICIES):
        tr = toy.generate(pol, 150, trials=trials, seed=300 + 2 * i)
        te = toy.generate(pol, 150, trials=trials, seed=301 + 2 * i, theta=tr.theta)
        with Timer() as t:
            m = learn_paper(tr.X, tr.U, policy="rbf")
        e = tc.evaluate(m, te.X, te.U, N=te.N, pi=te.pi, u_ns=te.u_ns)
        ok = (e["NCPE"] <= 1e-2).double().mean()
        rows.append(
            f"| {pol} | {fmt(e['NPPE'])} | {fmt(e['NCPE'])} | {fmt(e['NUPE'])} | {ok:.0%} | {t.seconds:.2f} |"
        )
        print(rows[-1], flush=True)
    return rows


def constant_path(trials: int) -> list[str]:
    rows = []
    for i, pol in enumerate(toy.POLICIES):
        d = toy.generate(pol, 150, trials=trials, seed=i)
        te = toy.generate(pol, 150, trials=trials, seed=1000 + i, theta=d.theta)
        with Timer() as t1:
            ns = learn_paper(d.X, d.U, max_rank=0)
            U_ns = ns.null_space_component(d.X)
        res = {}
        for name, kw in (("default rows (auto)", {}), ("state_dependent=False", {"state_dependent": False})):
            with Timer() as t:
                m = learn_paper(d.X, d.U, null_space_component=U_ns, **kw)
            e = tc.nppe(te.N, m.projection(te.X), te.pi, te.U)
            res[name] = (e, t.seconds, (m.ranks == 1).double().mean())
        (e0, s0, r0), (e1, s1, r1) = res.values()
        rows.append(
            f"| {pol} | {fmt(e0)} | {fmt(e1)} | {r0:.0%} / {r1:.0%} | {s0:.3f} | {s1:.4f} | {s0 / s1:.0f}× "
            f"| {t1.seconds:.2f} |"
        )
        print(rows[-1], flush=True)
    return rows


def ar10(trials: int) -> tuple[list[str], str]:
    from torch_constraints.systems.ar10 import AR10Hand

    hand = AR10Hand()
    trains = hand.generate_many([2 * i for i in range(trials)], AR10_N_TRAJ, AR10_N_STEPS)
    tests = hand.generate_many([2 * i + 1 for i in range(trials)], AR10_N_TRAJ, AR10_N_STEPS)
    train, test = Batch(trains), Batch(tests)
    groups = torch.arange(AR10_N_TRAJ * AR10_N_STEPS) // AR10_N_STEPS
    with Timer() as t:
        U_ns, _, _, _, _ = step1_restarts(train, groups, 5)
        m = learn_paper(train.X, train.U, null_space_component=U_ns, groups=groups, **AR10_ROWS)
        m.fit_policy(train.X, U_ns, policy="rbf", policy_basis=16, centres="kmeans")
    ev = tc.evaluate(m, test.X, test.U, N=test.N, pi=test.pi)
    B = trials

    def learnt_pi(x):
        return m.policy(x.reshape(B, -1, 4)).reshape(-1, 4)

    rows = []
    for name in ("down", "up"):
        button = hand.remote.buttons[name]
        target = torch.cat([button, torch.full((3,), float("nan"), dtype=button.dtype)])
        q_true = rollouts(hand, hand.projection, test.q0, button)
        pol = control.projected_policy(batched_projection(m, B), hand.task, target, AR10_GAIN_NEW, learnt_pi)
        q_l = control.rollout(test.q0, pol, AR10_ROLL_STEPS, hand.dt)
        p_l, p_t = tips(hand, q_l)[:, -1], tips(hand, q_true)[:, -1]
        gap = (p_l[:, :3] - p_t[:, :3]).norm(dim=-1)
        mid = (p_l[:, 3:] - p_t[:, 3:]).norm(dim=-1)  # the middle finger moves by pi only
        to_button = (p_l[:, :3] - button).norm(dim=-1)
        ok = (gap <= AR10_CRIT).double().mean()
        rows.append(
            f"| {name} | {gap.median() * 1e3:.4f} | {gap.max() * 1e3:.4f} | {ok:.0%} "
            f"| {to_button.median() * 1e3:.3f} | {mid.median() * 1e3:.3f} | {mid.max() * 1e3:.3f} |"
        )
        print(rows[-1], flush=True)
    info = (
        f"{trials} trials, ranks {m.ranks.tolist()}, NCPE median {ev['NCPE'].median() * 100:.3g} ×10⁻², "
        f"NUPE median {ev['NUPE'].median() * 100:.3g} ×10⁻²; learning {t.seconds:.0f} s"
    )
    return rows, info


CONST_HEAD = (
    "| π | NPPE default rows | NPPE closed form | rank 1 (default / closed) | rows s (default) "
    "| rows s (closed) | speed-up | step 1 s (shared) |\n|---|---|---|---|---|---|---|---|"
)


AR10_HEAD = (
    "| button | thumb gap median (mm) | thumb gap max (mm) | within 2 mm | thumb tip to button, median (mm) "
    "| middle tip gap median (mm) | middle gap max (mm) |\n|---|---|---|---|---|---|---|"
)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=50)
    ap.add_argument("--ar10-trials", type=int, default=3)
    ap.add_argument("--out", default="learnt_policy.md")
    args = parse_args(ap, argv, threads=1)
    warm_up()
    with Timer() as total:
        pol_rows = toy_policies(args.trials)
        const_rows = constant_path(args.trials)
        ar_rows, ar_info = ar10(args.ar10_trials) if args.ar10_trials > 0 else ([], "not run")
    cmd = "python experiments/ablations/learnt_policy.py"
    cmd += f" --trials {args.trials} --ar10-trials {args.ar10_trials}"
    text = f"""# From data alone: learnt null-space policy π̃, constant-constraint fast path

Made by `{cmd}`
in {total.seconds:.0f} s ({machine()}). Errors ×10⁻², mean ± s.d. (median).

## 1. Toy: π̃ learnt after steps 1–3 (`learn_constraints(X, U, policy="rbf")`, 16 RBFs)

NCPE = ‖N(π − π̃)‖²/σ²_π and NUPE = ‖π − π̃‖²/σ²_π on 150 test points (`tc.ncpe`, `tc.nupe`; σ²_π
the variance of the true π). NUPE includes the part of π along the constraint, which the data
never show. Target: NCPE ≤ 1e-2 (i.e. ≤ 1 ×10⁻²) for the linear and limit-cycle policies.

| π | NPPE | NCPE | NUPE | NCPE ≤ 1e-2 | seconds (all trials, batched) |
|---|---|---|---|---|---|
{chr(10).join(pol_rows)}

The sinusoidal policy is beyond 16 RBFs on [−1, 1]² (π has ~2 periods per axis), as in Table I.

## 2. State-independent constraints: closed form against the row search

Table I data ({args.trials} trials per policy), the same step-1 ũ_ns for both; NPPE on test data.
`state_dependent=False` (= `constraint_basis=1`): the rank-S row space minimising eq. (10) is
spanned by the S bottom eigenvectors of Σ(ũ_ns ũ_nsᵀ − ũ_ts ũ_tsᵀ) — one eigendecomposition.

{CONST_HEAD}
{chr(10).join(const_rows)}

## 3. AR10 hand: replay to both buttons with π̃ learnt too

As `experiments/ar10.py` (step 1 with 5 seeds, largest-energy exact fit; rows by default) and then
`model.fit_policy(X, u_ns, policy="rbf", policy_basis=16, centres="kmeans")`; rollouts of form (b)
`(I − Ñ)J⁺K(r′ − r) + Ñπ̃` from all 100 test start states per trial, thumb-tip distance (mm) to
the true-everything rollout at the end; criterion 2 mm. The middle finger (free: in the null
space) moves by π̃ alone, so its tip's gap shows the policy's error. {ar_info}.

{AR10_HEAD}
{chr(10).join(ar_rows)}
"""
    write(args.out, text)


if __name__ == "__main__":
    torch.set_default_dtype(torch.float64)
    main()
