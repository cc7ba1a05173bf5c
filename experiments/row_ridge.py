"""Algorithm 2 on the planar arm with a ridge on the state-dependent rows: accuracy and stability.

On the first trials of Table II (same data and seeds as ``table2.py``), step 1 is learnt once per
batch and the "learn a" rows (Algorithm 2, M = 50) are fitted with ``row_ridge`` 0 (the library
default, Table II), 1e-4 and 1e-3; then the same ridges on the toy constraint that turns with
the state (``table1.py``'s check). Stability: each fit is repeated from u~_ns × (1 + 1e-12 ξ)
(ξ standard normal, seeded) — a change at the rounding level — and the relative change of the
trial's NPPE is reported. Writes ``experiments/results/row_ridge.md``.

    python experiments/row_ridge.py [--trials 10]
"""

from __future__ import annotations

import argparse

import torch
from _common import Timer, fmt, g, machine, warm_up, write
from table2 import LABEL, N_STEPS, N_TRAJ, PAPER_NPPE_MEAN, Batch

import torch_constraints as tc
from torch_constraints.systems import toy
from torch_constraints.systems.planar_arm import SELECTIONS, PlanarArm

RIDGES = (0.0, 1e-4, 1e-3)
EPS = 1e-12


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=10)
    args = ap.parse_args(argv)
    warm_up()
    arm = PlanarArm()
    groups = torch.arange(N_TRAJ * N_STEPS) // N_STEPS
    rows = []
    with Timer() as total:
        for sel in SELECTIONS:
            ids = range(args.trials)
            train = Batch([arm.generate(sel, N_TRAJ, N_STEPS, seed=2 * i) for i in ids])
            test = Batch([arm.generate(sel, N_TRAJ, N_STEPS, seed=2 * i + 1) for i in ids])
            ns = tc.learn_constraints(
                train.X, train.U, ns_basis=100, centres="kmeans", max_rank=0, groups=groups
            )
            U_ns = ns.null_space_component(train.X)
            noise = torch.randn(U_ns.shape, generator=torch.Generator().manual_seed(0), dtype=U_ns.dtype)
            for ridge in RIDGES:
                fits = []
                for u in (U_ns, U_ns * (1 + EPS * noise)):
                    opts = dict(null_space_component=u, centres="kmeans", groups=groups, constraint_basis=50)
                    with Timer() as t:
                        model = tc.learn_constraints(train.X, train.U, row_ridge=ridge, **opts)
                    fits.append((model, t.seconds))
                (m0, secs), (m1, _) = fits
                e0 = tc.nppe(test.N, m0.projection(test.X), test.pi, test.U)
                e1 = tc.nppe(test.N, m1.projection(test.X), test.pi, test.U)
                change = ((e1 - e0).abs() / e0).median()
                ok = (m0.ranks == 2).double().mean()
                med = 100 * e0.median()
                bound = 2 * PAPER_NPPE_MEAN[sel][0]
                print(f"{sel} row_ridge {ridge:g}: NPPE {fmt(e0)}, change at 1e-12 {g(change)}", flush=True)
                rows.append(
                    f"| {LABEL[sel]} | {ridge:g} | {fmt(e0)} | {'✓' if med <= bound else '✗'} {bound:.3g} "
                    f"| {ok:.0%} | {g(change)} | {g((e1 - e0).abs().max() * 100)} "
                    f"| {secs / args.trials:.1f} |"
                )
        # The toy constraint that turns with the state (table1.py's check, same data).
        toy_rows = []
        tr = toy.generate("linear", 500, trials=20, seed=21, constraint="state_dependent")
        te = toy.generate("linear", 500, trials=20, seed=22, constraint="state_dependent")
        for ridge in RIDGES:
            model = tc.learn_constraints(tr.X, tr.U, ns_basis=36, row_ridge=ridge)
            e = tc.nppe(te.N, model.projection(te.X), te.pi, te.U)
            counts = torch.bincount(model.ranks, minlength=3).tolist()
            ranks = ", ".join(f"rank {k}: {c}" for k, c in enumerate(counts) if c)
            print(f"state-dependent toy, row_ridge {ridge:g}: NPPE median {g(e.median())}, ranks {ranks}")
            toy_rows.append(f"| {ridge:g} | {g(e.median())} | {g(e.max())} | {ranks} |")
    text = f"""# Algorithm 2 on the planar arm: a ridge on the state-dependent rows

The first {args.trials} trials of Table II per task space (`table2.py`'s data and seeds; Table II
has 50), step 1 learnt once (100 k-means RBFs), then the "learn a" rows (Algorithm 2, M = 50,
`row_model="auto"`) with `row_ridge` r: the penalty `r N Σ‖W − mean W‖²` on the RBF weights of
state-dependent row angles (pulling them towards a constant; 0 is the library's default). NPPE
×10⁻² on the test trajectories, mean ± s.d. (median); "≤ 2× paper": Table II's bound on the
median. "change": median over trials of |NPPE′ − NPPE| / NPPE, where NPPE′ is the same fit from
u~_ns × (1 + 10⁻¹² ξ) — a rounding-level change; "max Δ": the largest |NPPE′ − NPPE| (×10⁻²).
Made by `python experiments/row_ridge.py --trials {args.trials}` in {total.seconds:.0f} s ({machine()}).

| constraint | row_ridge | NPPE | ≤ 2× paper | correct rank | change | max Δ | s / trial (rows) |
|---|---|---|---|---|---|---|---|
{chr(10).join(rows)}

The same ridges on the toy constraint that turns with the state (`table1.py`'s check: a(x) at
the angle π/3 + 0.6 x₁ + 0.4 x₂, 500 points, 20 trials, `ns_basis=36`; NPPE absolute, true rank 1):

| row_ridge | NPPE median | NPPE max | ranks (trials) |
|---|---|---|---|
{chr(10).join(toy_rows)}

So the ridge is no default: it helps the arm's Algorithm 2 rows on these trials, but it stops
a row that turns fast from turning, and there the rank comes out wrong. A ridge per problem chosen
on held-out data would be the next thing to try. It does not make every arm trial stable at the
rounding level either (see "max Δ").
"""
    write("row_ridge.md", text)


if __name__ == "__main__":
    main()
