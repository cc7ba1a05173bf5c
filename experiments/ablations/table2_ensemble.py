"""Table II's "learn a" as a seed ensemble: what it takes to reach the paper's means.

Issue 26 asks for a single Algorithm 2 fit at the paper's Table II means; Fig. 5 replays the
unseen target within 2 % only with a six-seed ensemble. On the first trials of Table II per
task space (``table2.py``'s data and seeds), each of ``--members`` seeds runs Table II's two
calls (step 1 with 100 k-means RBFs, then the "learn a" rows, M = 50, on that u~_ns; library
defaults otherwise), and :class:`~torch_constraints.ConstraintEnsemble` combines the members
of each trial (the projector nearest their mean; the majority rank). Seed 0 alone is the
single fit of ``table2.py``. NPPE on the test trajectories. Writes
``experiments/results/table2_ensemble.md``.

    python experiments/ablations/table2_ensemble.py [--trials 10] [--members 6]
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
    ap.add_argument("--members", type=int, default=6)
    args = parse_args(ap, argv, threads=2)
    warm_up()
    rows = []
    with Timer() as total:
        for sel, train, test in table2_sets(args.trials):
            common = dict(centres="kmeans", groups=ARM_GROUPS)
            members = []  # per seed: the batched model of all trials
            with Timer() as t:
                for s in range(args.members):
                    ns = tc.learn_constraints(train.X, train.U, ns_basis=100, max_rank=0, seed=s, **common)
                    u = ns.null_space_component(train.X).detach()
                    members.append(
                        tc.learn_constraints(
                            train.X, train.U, constraint_basis=50, null_space_component=u, seed=s, **common
                        )
                    )
            single = tc.nppe(test.N, members[0].projection(test.X), test.pi, test.U)
            ens = [tc.ConstraintEnsemble([m[i] for m in members]) for i in range(args.trials)]
            e = torch.stack(
                [
                    tc.nppe(test.N[i], ens[i].projection(test.X[i]), test.pi[i], test.U[i])
                    for i in range(args.trials)
                ]
            )
            ok1 = (members[0].ranks == 2).double().mean()
            okE = torch.tensor([float(en.rank == 2) for en in ens]).mean()
            paper = TABLE2_PAPER_NPPE_MEAN[sel][0]
            per_fit = t.seconds / (args.trials * args.members)
            print(
                f"{sel}: single {fmt(single)}, ensemble {fmt(e)}, {per_fit:.1f} s per member fit", flush=True
            )
            rows.append(
                f"| {TABLE2_LABEL[sel]} | seed 0 alone | {fmt(single)} | {g(100 * single.max())} "
                f"| {paper:.3g} | {ok1:.0%} | {per_fit:.1f} |"
            )
            rows.append(
                f"| {TABLE2_LABEL[sel]} | ensemble of {args.members} | {fmt(e)} | {g(100 * e.max())} "
                f"| {paper:.3g} | {okE:.0%} | {args.members * per_fit:.1f} |"
            )
    cmd = f"python experiments/ablations/table2_ensemble.py --trials {args.trials} --members {args.members}"
    text = f"""# Table II's "learn a" as a seed ensemble

The first {args.trials} trials of Table II per task space (`table2.py`'s data and seeds). Each of
{args.members} seeds (0 to {args.members - 1}) runs Table II's step 1 (100 k-means RBFs) and its
"learn a" rows (Algorithm 2, M = 50, library defaults, validation by trajectory) on that u~_ns;
`tc.ConstraintEnsemble` combines a trial's members (the projector nearest their mean, the
majority rank). "seed 0 alone" is `table2.py`'s single fit. NPPE ×10⁻² on the test
trajectories, mean ± s.d. (median); "largest": the largest trial's; seconds: step 1 and rows
per trial (batched calls divided by the trials), for the ensemble all its members.

Made by `{cmd}` ({machine()}), {total.seconds:.0f} s.

| constraint | model | NPPE (test) | largest | paper's mean | rank 2 | s / trial |
|---|---|---|---|---|---|---|
{chr(10).join(rows)}
"""
    write("table2_ensemble.md", text)


if __name__ == "__main__":
    main()
