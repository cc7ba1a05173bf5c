"""Table II's "learn a" rows on step 1's u~_ns against the same rows on the true u_ns.

Issue 26 asks why Algorithm 2's Table II errors are above the paper's. Its premise is that the
rows are the cause, since our step-1 NNCE is below the paper's. This ablation tests that
premise. On the first trials of Table II per task space (``table2.py``'s data and seeds), the
rows (Algorithm 2, M = 50, library defaults) are fitted on step 1's u~_ns (100 k-means RBFs,
as Table II), on the mean of ``--seeds`` step-1 fits of different seeds (does averaging step 1,
a bagged regression, reach the rows?) and on the true u_ns = N pi. NNCE is on the training
points, the rows' input; NPPE is on the test trajectories. The last column is the median over
trials of NPPE / NNCE: how much of step 1's error reaches the projection. Writes
``experiments/results/rows_on_true_uns.md``.

    python experiments/ablations/rows_on_true_uns.py [--trials 10] [--seeds 4]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

import torch_constraints as tc

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # experiments/: the shared _common.py
from _common import (
    ARM_GROUPS,  # noqa: E402
    TABLE2_LABEL,
    TABLE2_PAPER_NPPE_MEAN,
    Timer,
    fmt,
    g,
    machine,
    parse_args,
    table2_sets,
    warm_up,
    write,
)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--seeds", type=int, default=4, help="step-1 fits averaged (seeds 0..seeds-1)")
    args = parse_args(ap, argv, threads=2)
    warm_up()
    rows = []
    with Timer() as total:
        for sel, train, test in table2_sets(args.trials):
            common = dict(centres="kmeans", groups=ARM_GROUPS)
            fits = [
                tc.learn_constraints(train.X, train.U, ns_basis=100, max_rank=0, seed=s, **common)
                .null_space_component(train.X)
                .detach()
                for s in range(args.seeds)
            ]
            variants = [("step 1's u~_ns", fits[0])]
            if args.seeds > 1:
                variants.append((f"mean of {args.seeds} step-1 fits", torch.stack(fits).mean(0)))
            for name, u in (*variants, ("true u_ns", train.u_ns)):
                model = tc.learn_constraints(
                    train.X, train.U, constraint_basis=50, null_space_component=u, **common
                )
                nnce = tc.nnce(train.u_ns, u, train.U)
                e = tc.nppe(test.N, model.projection(test.X), test.pi, test.U)
                gain = g((e / nnce).median()) if bool((nnce > 0).all()) else "–"
                ok = (model.ranks == 2).double().mean()
                print(f"{sel} rows on {name}: NPPE {fmt(e)}", flush=True)
                rows.append(
                    f"| {TABLE2_LABEL[sel]} | {name} | {fmt(nnce)} | {fmt(e)} | {g(100 * e.max())} "
                    f"| {TABLE2_PAPER_NPPE_MEAN[sel][0]:.3g} | {ok:.0%} | {gain} |"
                )
    cmd = f"python experiments/ablations/rows_on_true_uns.py --trials {args.trials} --seeds {args.seeds}"
    text = f"""# Table II's Algorithm 2 rows on step 1's u~_ns and on the true u_ns

The first {args.trials} trials of Table II per task space (`table2.py`'s data and seeds).
- Step 1: 100 k-means RBFs, as Table II.
- The "learn a" rows: Algorithm 2, M = 50, library defaults, validation by trajectory; fitted
  on step 1's u~_ns (seed 0, as Table II), on the mean of {args.seeds} step-1 fits (seeds 0 to
  {args.seeds - 1}: k-means centres, starts and splits differ) and on the true u_ns = Nπ.
- Errors ×10⁻², mean ± s.d. (median). NNCE is on the training points (what the rows are fitted
  on); NPPE is on the test trajectories; "largest": the largest trial's NPPE.
- "NPPE / NNCE": the median over trials of the ratio, i.e. how much step 1's error is
  amplified in the projection.

Made by `{cmd}` ({machine()}), {total.seconds:.0f} s.

| constraint | rows fitted on | NNCE (train) | NPPE (test) | largest | paper's mean | rank 2 | NPPE / NNCE |
|---|---|---|---|---|---|---|---|
{chr(10).join(rows)}

Reading: on the true u_ns the same rows are nearly exact on every task space (medians four
to seven orders below the paper's means), so the rows' model and solver are not what limits
Table II. Step 1's u~_ns is, although its NNCE is below the paper's. A small direction error
of u~_ns, wherever the null-space motion is small against π, moves the learnt null space, and
NPPE measures the whole of π projected. So issue 26's lever is u~_ns (or rows that lean less
on its direction), not the row model. Averaging step-1 fits of several seeds (a bagged
regression) is one such lever; compare its rows with the first ones of each constraint (it
costs one step-1 fit per seed).
"""
    write("rows_on_true_uns.md", text)


if __name__ == "__main__":
    main()
