"""Speed benchmarks, printed and written to ``experiments/results/bench.md``.

(a) the median single Table I trial (steps 1–3, 150 points, one problem per call) and the whole
of Table I (150 trials, batched per policy); (b) Levenberg–Marquardt against torch.optim.LBFGS on
the same single trials; (c) one Table II trial of the planar arm (2 500 points) for both methods;
(d) batched FK + Jacobians of the arm's URDF chain (pytorch-kinematics) at N = 1e4 and 1e5.

    python experiments/bench.py
"""

from __future__ import annotations

import statistics

import torch
from _common import Timer, machine, warm_up, write

import torch_constraints as tc
from torch_constraints.systems import toy
from torch_constraints.systems.planar_arm import PlanarArm


def table2_trial(selection: str = "xz") -> dict[str, float]:
    """Seconds of one Table II trial (settings of experiments/table2.py), per stage."""
    arm = PlanarArm()
    d = arm.generate(selection, 50, 50, seed=0)
    with Timer() as t1:
        ns = tc.learn_constraints(d.X, d.U, ns_basis=100, centres="kmeans", max_rank=0, groups=d.traj)
        U_ns = ns.null_space_component(d.X)
    common = dict(null_space_component=U_ns, centres="kmeans", groups=d.traj)
    with Timer() as ta:
        tc.learn_constraints(d.X, d.U, constraint_basis=50, **common)
    with Timer() as tl:
        tc.learn_constraints(d.X, d.U, features=lambda X: arm.task(X)[1], constraint_basis=16, **common)
    return {"step1": t1.seconds, "a": ta.seconds, "λ": tl.seconds}


def jacobian_times(sizes=(10_000, 100_000), repeats: int = 3) -> dict[int, float]:
    """Median seconds of ``planar_task`` (FK + 6xD Jacobian via pytorch-kinematics, float64)."""
    arm = PlanarArm()
    g = torch.Generator().manual_seed(0)
    out = {}
    for n in sizes:
        q = torch.rand(n, 3, generator=g, dtype=torch.float64) * 3 - 1.5
        arm.task(q[:10])
        times = []
        for _ in range(repeats):
            with Timer() as t:
                arm.chain.jacobian(q)
            times.append(t.seconds)
        out[n] = statistics.median(times)
    return out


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
    t2 = table2_trial()
    print(f"Table II trial (x, z): {t2}")
    lines.append(f"| Table II trial (x, z), step 1 (M = 100, 2 500 points) | {t2['step1']:.2f} s |")
    lines.append(f"| Table II trial, learn a rows (Alg. 2, M = 50) | {t2['a']:.2f} s |")
    lines.append(f"| Table II trial, learn λ rows (Alg. 1, M = 16) | {t2['λ']:.2f} s |")
    lines.append(
        f"| **Table II trial, learn a / learn λ (steps 1–3)** | **{t2['step1'] + t2['a']:.2f} s / "
        f"{t2['step1'] + t2['λ']:.2f} s** |"
    )
    for n, sec in jacobian_times().items():
        print(f"Jacobian N={n}: {sec:.3f} s")
        lines.append(f"| arm FK + Jacobian (6×3, pytorch-kinematics), N = {n:.0e} | {sec * 1e3:.1f} ms |")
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
