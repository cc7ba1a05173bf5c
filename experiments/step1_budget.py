"""Table I against the budget of step 1's model selection: how much time the candidate fits
cost and what fewer of them would lose.

Step 1 ranks every start (least-squares regression, a perturbation of it, projection starts)
at every RBF width (4) by held-out eq. (6) after ``select_iter`` LM iterations: 16 candidate
fits per problem, about two thirds of a Table I call. Here Table I (paper settings, the seeds
of ``table1.py``, 150 trials) is rerun with fewer iterations (``select_iter``) or fewer starts
(``ns_restarts=1``), each configuration timed over the three batched calls (best of
``--repeats``). Writes ``experiments/results/step1_budget.md``.

    python experiments/step1_budget.py [--repeats 3]
"""

from __future__ import annotations

import argparse

from _common import Timer, evaluate, g, machine, parse_args, warm_up, write
from bench import machine_probe

import torch_constraints as tc
from torch_constraints.systems import toy

CONFIGS = [
    ("defaults (select_iter = 30, ns_restarts = 2)", {}),
    ("select_iter = 20", {"select_iter": 20}),
    ("select_iter = 15", {"select_iter": 15}),
    ("select_iter = 10", {"select_iter": 10}),
    ("ns_restarts = 1", {"ns_restarts": 1}),
    ("select_iter = 15, ns_restarts = 1", {"select_iter": 15, "ns_restarts": 1}),
]


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    args = parse_args(ap, argv, threads=2)
    warm_up()
    data = []
    for i, policy in enumerate(toy.POLICIES):
        train = toy.generate(policy, 150, trials=50, seed=i)
        test = toy.generate(policy, 150, trials=50, seed=1000 + i, theta=train.theta)
        data.append((train, test))
    before = machine_probe()
    rows, base = [], None
    for label, kw in CONFIGS:
        best, cells = float("inf"), []
        for rep in range(args.repeats):
            total = 0.0
            for train, test in data:
                with Timer() as t:
                    model = tc.learn_constraints(train.X, train.U, **kw)
                total += t.seconds
                if rep == 0:  # deterministic: the errors of one repeat are those of all
                    e = evaluate(model, test)["NPPE"] * 100
                    ok = (model.ranks == 1).float().mean().item()
                    cells.append(f"{g(e.median())} / {g(e.mean())} | {ok:.0%}")
            best = min(best, total)
        base = base or best
        print(f"{label:40s} {best:.2f} s  " + "  ".join(cells), flush=True)
        rows.append(f"| {label} | {best:.2f} ({best / base:.0%}) | {' | '.join(cells)} |")
    after = machine_probe()
    text = f"""# Table I against step 1's model-selection budget

Table I with the paper's settings (M = 16 both steps; `table1.py`'s data and seeds, 3 × 50
trials, one batched call per policy). Seconds: the three calls, best of {args.repeats} (share
of the defaults' time); NPPE ×10⁻² on test data, median / mean, and the correct-rank rate.
Made by `python experiments/step1_budget.py` ({machine()}). Machine probe (see `bench.md`):
{before[0]:.0f} GFLOP/s before, {after[0]:.0f} after. Compare the rows with each other, not with
other files' seconds; even so the shares move by up to ~15 % between runs of this script on
these shared machines (`ns_restarts = 1`: 81 % and 96 % in two runs).

| step-1 selection | seconds | linear NPPE | rank | limit cycle NPPE | rank | sinusoidal NPPE | rank |
|---|---|---|---|---|---|---|---|
{chr(10).join(rows)}

Issue targets on the medians: linear ≤ 1e-5 ×10⁻² (1e-7 absolute), limit cycle ≤ 0.002,
sinusoidal ≤ 0.5; correct rank ≥ 98 %. Table I ≤ 3 s (issue 5) from the defaults' 4.13 s in
the fastest machine state measured (`bench.md`) needs a time share of at most 73 %. The
defaults are not changed here: any change of step 1 changes u~_ns at the rounding level on
the arm too, and Algorithm 2's rows there follow such changes chaotically
(`fig5_sensitivity.md`), so adopting one means remaking Table II, Fig. 5 and AR10.
"""
    write("step1_budget.md", text)


if __name__ == "__main__":
    main()
