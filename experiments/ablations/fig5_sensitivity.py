"""How stable is Algorithm 2's replay at Fig. 5's new target? Row-model settings against rollouts.

For each task space of Fig. 5 (same data, start state and targets as ``fig5.py``), u~_ns is
learnt once (100 k-means RBFs) and the "learn a" rows (Algorithm 2) are refitted on it with a
few row-model settings. Each model's test NPPE and eq. (10) (in-distribution: the test
trajectories) are set against the end-effector distance between its rollout and the
true-constraint rollout, for the training target and the new r′ (form (b), as in Fig. 5).
Writes ``experiments/results/fig5_sensitivity.md``.

    python experiments/ablations/fig5_sensitivity.py
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

import torch_constraints as tc
from torch_constraints import control
from torch_constraints.objectives import eq10
from torch_constraints.systems.planar_arm import PAPER_SELECTIONS, PlanarArm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # experiments/: the shared _common.py
from _common import (  # noqa: E402
    ARM_N_STEPS,
    ARM_N_TRAJ,
    FIG5_CRITERION,
    FIG5_LABEL,
    FIG5_SEED,
    Timer,
    g,
    learn_paper,
    learnt_policy,
    machine,
    parse_args,
    rollout_targets,
    true_policy,
    warm_up,
    write,
)

SETTINGS = [  # label, learn_constraints options of the rows (Fig. 5 / Table II: the first)
    ("M = 50 (Fig. 5's setting)", {"constraint_basis": 50}),
    ("M = 50, row_ridge 1e-4", {"constraint_basis": 50, "row_ridge": 1e-4}),
    ("M = 50, row_ridge auto", {"constraint_basis": 50, "row_ridge": "auto"}),
    ("M = 50, row_ridge 1e-3", {"constraint_basis": 50, "row_ridge": 1e-3}),
    ("M = 50, row_ridge 1e-2", {"constraint_basis": 50, "row_ridge": 1e-2}),
    ("M = 50, constraint_width 2", {"constraint_basis": 50, "constraint_width": 2.0}),
    ("M = 100, row_ridge 1e-3", {"constraint_basis": 100, "row_ridge": 1e-3}),
]


def main(argv=None) -> None:
    parse_args(argparse.ArgumentParser(description=__doc__.splitlines()[0]), argv, threads=2)
    warm_up()
    arm = PlanarArm()
    rows, flips = [], []
    with Timer() as total:
        for sel in PAPER_SELECTIONS:
            train = arm.generate(sel, ARM_N_TRAJ, ARM_N_STEPS, seed=FIG5_SEED)
            test = arm.generate(sel, ARM_N_TRAJ, ARM_N_STEPS, seed=FIG5_SEED + 1)
            targets = rollout_targets(sel, train)
            start = train.q_traj[0, 0].expand(2, 3)

            def tip(traj):
                return arm.task(traj.reshape(-1, 3))[0].reshape(2, -1, 3)[..., :2]

            traj_true = control.rollout(start, true_policy(arm, sel, targets), ARM_N_STEPS, arm.dt)
            far = torch.cdist(traj_true[1], train.X).min(1).values.max()
            base = learn_paper(
                train.X, train.U, ns_basis=100, constraint_basis=50, centres="kmeans", groups=train.traj
            )
            uns_train, uns_test = base.null_space_component(train.X), base.null_space_component(test.X)
            for label, kw in SETTINGS:
                opts = dict(null_space_component=uns_train, centres="kmeans", groups=train.traj, **kw)
                model = learn_paper(train.X, train.U, **opts)
                N_l = model.projection(test.X)
                e10 = eq10(uns_test, test.U - uns_test, N_l) / test.U.square().sum()
                nppe = tc.nppe(test.N, N_l, test.pi, test.U) * 100
                policy = learnt_policy(arm, model, "learn a", targets)
                traj = control.rollout(start, policy, ARM_N_STEPS, arm.dt)
                d = (tip(traj) - tip(traj_true)).norm(dim=-1)
                ok = ["✓" if d[j, -1] <= FIG5_CRITERION else "✗" for j in range(2)]
                print(f"{sel:5s} {label:28s} NPPE {g(nppe)} r* {d[0, -1]:.3f} r′ {d[1, -1]:.3f}", flush=True)
                rows.append(
                    f"| {FIG5_LABEL[sel]} | {label} | {model.rank} | {g(nppe)} | {g(e10)} "
                    f"| {d[0, -1]:.3f} {ok[0]} | {d[1, -1]:.3f} {ok[1]} | {d[1].max():.3f} | {far:.2f} |"
                )
            if sel != "xz":
                continue
            # The same fit from u~_ns perturbed at (and above) the rounding level.
            gen = torch.Generator().manual_seed(0)
            noise = torch.randn(uns_train.shape, generator=gen, dtype=uns_train.dtype)
            for eps in (0.0, 1e-14, 1e-12, 1e-10, 1e-8, 1e-6):
                opts = dict(centres="kmeans", groups=train.traj, constraint_basis=50)
                model = learn_paper(
                    train.X, train.U, null_space_component=uns_train * (1 + eps * noise), **opts
                )
                A = model.constraint(train.X)
                varying = int((A.std(0).amax(-1) > 1e-9).sum())  # rows that change with the state
                policy = learnt_policy(arm, model, "learn a", targets)
                d = (tip(control.rollout(start, policy, ARM_N_STEPS, arm.dt)) - tip(traj_true)).norm(dim=-1)
                nppe = tc.nppe(test.N, model.projection(test.X), test.pi, test.U) * 100
                flips.append(f"| {eps:g} | {varying} of {model.rank} | {g(nppe)} | {d[1, -1]:.3f} |")
    text = f"""# Fig. 5, Algorithm 2: row-model settings against the replay at the new target

Same data, start state and targets as `fig5.py` (50 × 50 training and test steps, seed 0 / 1);
u~_ns learnt once per task space (100 k-means RBFs, as in Fig. 5), then the "learn a" rows
refitted on it with each setting. NPPE ×10⁻² and eq. (10) (normalised by Σ‖u‖²) on the test
trajectories; then the end-effector distance between the learnt and the true-constraint rollout
(form (b), 50 steps) at the end, for the training target r* and the new r′ (✓: ≤ {FIG5_CRITERION:.3f},
2 % of the reach), and its maximum over the r′ path. "r′ path off data": the largest
joint-space distance (rad) of the true r′ rollout from the nearest training state.
Made by `python experiments/ablations/fig5_sensitivity.py` in {total.seconds:.0f} s ({machine()}).

| task space | rows | rank | NPPE | eq. (10) | r* final | r′ final | r′ max | r′ path off data |
|---|---|---|---|---|---|---|---|---|
{chr(10).join(rows)}

## (x, z), Fig. 5's setting, from u~_ns × (1 + ε ξ) (ξ standard normal, seeded)

"state-dependent rows": rows of Ã that change with the state, i.e. the row model that
`row_model="auto"` chose by held-out eq. (10) (0: constant rows; 1: "mixed", constant rows with
the last one state-dependent).

| ε | state-dependent rows | NPPE | r′ final |
|---|---|---|---|
{chr(10).join(flips)}

The replay at r′ is not predicted by the in-distribution errors: on (x, z) the setting with the
lowest test NPPE and eq. (10) (`constraint_width` 2) has the worst r′ rollout, on (x, ψ) the
best; no one setting passes every task space. Nor is the fit stable: from u~_ns changed at
the rounding level `row_model="auto"` switches between constant and "mixed" rows, and the
"mixed" fits replay r′ anywhere from 0.1 to 0.5 at about the same test NPPE (table above;
`fig5.py`, one call, chose "mixed": r′ 0.43 with one torch thread, 0.20 with two). In runs
traced while writing this, the held-out eq. (10) of the "mixed" candidate
ranged 0.13–0.98 between such perturbations (constant rows: 2.91 in every run), across the
0.1 ratio that decides: its state-dependent last row (eq. 8, restarts) ends in a different fit each time.
The r′ rollouts also leave the training states, where the RBF rows extrapolate. Algorithm 1
(rows of the known Jacobian) has neither problem.
"""
    write("fig5_sensitivity.md", text)


if __name__ == "__main__":
    main()
