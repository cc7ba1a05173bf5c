"""Table I against the budget of step 1's model selection: how much time the candidate fits
cost and what fewer of them would lose.

Step 1 ranks every start (least-squares regression, a perturbation of it, projection starts)
at every RBF width (4) by held-out eq. (6) after ``select_iter`` LM iterations: 16 candidate
fits per problem, about two thirds of a Table I call. Here Table I (paper settings, the seeds
of ``table1.py``, 150 trials) is rerun with fewer iterations (``select_iter``) or fewer starts
(``ns_restarts=1``), or by successive halving (``select_keep``: all candidates a third of the
iterations, then only the best few the rest), each configuration timed over the three batched
calls (best of ``--repeats``). Writes ``experiments/results/step1_budget.md``.

    python experiments/ablations/step1_budget.py [--repeats 3]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch_constraints as tc
from torch_constraints.systems import toy
from torch_constraints.systems.planar_arm import PlanarArm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # experiments/: the shared _common.py
from _common import (
    ARM_GROUPS,  # noqa: E402
    Timer,
    evaluate,
    g,
    learn_paper,
    machine,
    machine_probe,
    parse_args,
    table2_data,
    warm_up,
    write,
)

CONFIGS = [
    ("defaults (select_iter = 30, ns_restarts = 2)", {}),
    ("select_iter = 20", {"select_iter": 20}),
    ("select_iter = 15", {"select_iter": 15}),
    ("select_iter = 10", {"select_iter": 10}),
    ("ns_restarts = 1", {"ns_restarts": 1}),
    ("select_iter = 15, ns_restarts = 1", {"select_iter": 15, "ns_restarts": 1}),
    ("successive halving, select_keep = 4", {"select_keep": 4}),
    ("successive halving, select_keep = 2", {"select_keep": 2}),
    ("successive halving, select_keep = 1", {"select_keep": 1}),
]


ARM_CONFIGS = [CONFIGS[0], CONFIGS[2], CONFIGS[7]]  # defaults, select_iter 15, select_keep 2


def arm_step1(trials: int) -> list[str]:
    """Step 1 of Table II's first ``trials`` (x, z) trials (its data, seeds and options) under
    ``ARM_CONFIGS``: seconds of the batched call and test NNCE."""
    arm = PlanarArm()
    groups = ARM_GROUPS
    train, test = table2_data(arm, "xz", range(trials))
    rows, base = [], None
    for label, kw in ARM_CONFIGS:
        with Timer() as t:
            ns = learn_paper(
                train.X, train.U, ns_basis=100, centres="kmeans", max_rank=0, groups=groups, **kw
            )
        e = tc.nnce(test.u_ns, ns.null_space_component(test.X), test.U) * 100
        base = base or t.seconds
        print(f"arm step 1, {label}: {t.seconds:.1f} s, NNCE {g(e.median())} / {g(e.mean())}", flush=True)
        share = t.seconds / base
        rows.append(f"| {label} | {t.seconds:.1f} ({share:.0%}) | {g(e.median())} / {g(e.mean())} |")
    return rows


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--arm-trials", type=int, default=5, help="Table II (x, z) trials for step 1")
    args = parse_args(ap, argv, threads=2)
    warm_up()
    data = []
    for i, policy in enumerate(toy.POLICIES):
        train = toy.generate(policy, 150, trials=50, seed=i)
        test = toy.generate(policy, 150, trials=50, seed=1000 + i, theta=train.theta)
        data.append((train, test))
    before = machine_probe()
    # Repeats interleaved (all configurations once, then again): the machine's drift within
    # the run then reaches every configuration alike.
    best = {label: float("inf") for label, _ in CONFIGS}
    cells = {}
    for rep in range(args.repeats):
        for label, kw in CONFIGS:
            total = 0.0
            for train, test in data:
                with Timer() as t:
                    model = learn_paper(train.X, train.U, **kw)
                total += t.seconds
                if rep == 0:  # deterministic: the errors of one repeat are those of all
                    e = evaluate(model, test)["NPPE"] * 100
                    ok = (model.ranks == 1).float().mean().item()
                    cells.setdefault(label, []).append(f"{g(e.median())} / {g(e.mean())} | {ok:.0%}")
            best[label] = min(best[label], total)
            print(f"{label:40s} {total:.2f} s  " + "  ".join(cells[label]), flush=True)
    base = best[CONFIGS[0][0]]
    rows = [
        f"| {label} | {best[label]:.2f} ({best[label] / base:.0%}) | {' | '.join(cells[label])} |"
        for label, _ in CONFIGS
    ]
    arm_rows = arm_step1(args.arm_trials)
    after = machine_probe()
    text = f"""# Table I against step 1's model-selection budget

Table I with the paper's settings (M = 16 both steps; `table1.py`'s data and seeds, 3 × 50
trials, one batched call per policy). Seconds: the three calls, best of {args.repeats} repeats
interleaved over the configurations (share of the defaults' time); NPPE ×10⁻² on test data,
median / mean, and the correct-rank rate.
Made by `python experiments/ablations/step1_budget.py` ({machine()}). Machine probe (see `bench.md`):
{before[0]:.0f} GFLOP/s before, {after[0]:.0f} after. Compare the rows with each other, not with
other files' seconds; even so the shares move by up to ~15 % between runs of this script on
these shared machines (`ns_restarts = 1`: 81 % and 96 % in two runs before the repeats were interleaved).
Successive halving (`select_keep = k`): every candidate gets `select_iter // 3` = 10
iterations, then only each problem's k best by held-out eq. (6) go on to 30.

| step-1 selection | seconds | linear NPPE | rank | limit cycle NPPE | rank | sinusoidal NPPE | rank |
|---|---|---|---|---|---|---|---|
{chr(10).join(rows)}

Step 1 of the arm (Table II's first {args.arm_trials} (x, z) trials, its options: 100 k-means
RBFs, 2 500 points, groups by trajectory; one batched call, seconds once; test NNCE ×10⁻²,
median / mean; Table II's 50 trials: 0.157 / 0.223):

| step-1 selection | seconds | NNCE |
|---|---|---|
{chr(10).join(arm_rows)}

On the arm the smaller budgets cost step 1 itself: NNCE about doubles (the 100-RBF fits need
the iterations that the toy's 16-RBF fits do not), so none of them is a default there either.

Issue targets on the medians: linear ≤ 1e-5 ×10⁻² (1e-7 absolute), limit cycle ≤ 0.002,
sinusoidal ≤ 0.5; correct rank ≥ 98 %. Table I ≤ 3 s (issue 5): the defaults' time in one
call is in `bench.md`; a share of at most 3 s over that time would be needed. The
defaults are not changed here: any change of step 1 changes u~_ns at the rounding level on
the arm too, and Algorithm 2's rows there follow such changes chaotically
(`fig5_sensitivity.md`), so adopting one means remaking Table II, Fig. 5 and AR10.
"""
    write("step1_budget.md", text)


if __name__ == "__main__":
    main()
