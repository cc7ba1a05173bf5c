"""Speed benchmarks, printed and written to ``experiments/results/bench.md``.

(a) the median single Table I trial (steps 1–3, 150 points, one problem per call) and the whole
of Table I (150 trials, batched per policy); (b) Levenberg–Marquardt against torch.optim.LBFGS on
the same single trials.

    python experiments/bench.py
"""

from __future__ import annotations

import statistics

import torch
from _common import Timer, machine, warm_up, write

import torch_constraints as tc
from torch_constraints.systems import toy


def single_trials(policy: str, n: int, solver: str = "lm") -> list[float]:
    data = toy.generate(policy, 150, trials=n, seed=7)
    times = []
    for i in range(n):
        with Timer() as t:
            tc.learn_constraints(data.X[i], data.U[i], solver=solver)
        times.append(t.seconds)
    return times


def main() -> None:
    warm_up()
    lines = []
    singles = {}
    for policy in toy.POLICIES:
        singles[policy] = single_trials(policy, 10)
        print(f"single trial {policy}: median {statistics.median(singles[policy]):.3f} s")
    all_single = [t for ts in singles.values() for t in ts]
    table1 = {}
    for policy in toy.POLICIES:
        d = toy.generate(policy, 150, trials=50, seed=toy.POLICIES.index(policy))
        with Timer() as t:
            tc.learn_constraints(d.X, d.U)
        table1[policy] = t.seconds
        print(f"Table I {policy}, 50 trials batched: {t.seconds:.2f} s")
    total = sum(table1.values())
    lbfgs = single_trials("limit_cycle", 3, solver="lbfgs")
    lm = singles["limit_cycle"]
    lines.append("| measurement | value |")
    lines.append("|---|---|")
    for policy in toy.POLICIES:
        lines.append(
            f"| single Table I trial, {policy} (median of 10) | {statistics.median(singles[policy]):.3f} s |"
        )
    lines.append(
        f"| single Table I trial, all policies (median of 30) | {statistics.median(all_single):.3f} s |"
    )
    for policy in toy.POLICIES:
        lines.append(f"| Table I, {policy}: 50 trials in one batched call | {table1[policy]:.2f} s |")
    lines.append(f"| **Table I, all 150 trials** | **{total:.2f} s** |")
    lines.append(
        f"| single limit-cycle trial, solver='lbfgs' (median of 3) | {statistics.median(lbfgs):.2f} s "
        f"(LM: {statistics.median(lm):.3f} s) |"
    )
    text = f"""# Benchmarks

Steps 1–3 (eq. 6; rows by eq. 8, the last refined by eq. 10; rank by eq. 10) with default
options, float64, on {machine()}. Made by `python experiments/bench.py`; times exclude one
warm-up call per process. The C peer, for comparison: ~0.15–0.19 s per trial, ~45 s for the
150 trials, and it aborts in 29–56 % of trials.

{chr(10).join(lines)}
"""
    write("bench.md", text)


if __name__ == "__main__":
    torch.set_default_dtype(torch.float64)
    main()
