"""Fig. 5, Algorithm 2: seed ensembles against single fits at the new target r′.

Same data, start state and targets as ``fig5.py``. For each task space, 12 "learn a" models
(Fig. 5's options) with seeds 0…11 are learnt; two disjoint sets of six seeds each give a
:class:`torch_constraints.ConstraintEnsemble` of their first three and of all six members.
Reported: the end-effector distance at the end of the form (b) rollout to the true-constraint
rollout, for the training target r* and the new r′, of every ensemble, and how many single
members end within the criterion. Last, where single fits go wrong: the rows refitted on the
*true* u_ns (``null_space_component=``), against step 1's u~_ns and its direction error.
Writes ``experiments/results/fig5_ensemble.md``.

    python experiments/ablations/fig5_ensemble.py
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

from torch_constraints import control
from torch_constraints.ensemble import ConstraintEnsemble
from torch_constraints.systems.planar_arm import PAPER_SELECTIONS, PlanarArm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # experiments/: the shared _common.py
from _common import (  # noqa: E402
    ARM_N_STEPS,
    ARM_N_TRAJ,
    FIG5_CRITERION,
    FIG5_LABEL,
    FIG5_SEED,
    Timer,
    learn_fig5,
    learn_paper,
    machine,
    parse_args,
    rollout_targets,
    true_policy,
    warm_up,
    write,
)

SETS = (range(0, 6), range(6, 12))


def main(argv=None) -> None:
    parse_args(argparse.ArgumentParser(description=__doc__.splitlines()[0]), argv, threads=2)
    warm_up()
    arm = PlanarArm()
    rows, member_rows, truth_rows = [], [], []
    with Timer() as total:
        for sel in PAPER_SELECTIONS:
            train = arm.generate(sel, ARM_N_TRAJ, ARM_N_STEPS, seed=FIG5_SEED)
            targets = rollout_targets(sel, train)
            start = train.q_traj[0, 0].expand(2, 3)

            def tip(traj):
                return arm.task(traj.reshape(-1, 3))[0].reshape(2, -1, 3)[..., :2]

            tip_true = tip(control.rollout(start, true_policy(arm, sel, targets), ARM_N_STEPS, arm.dt))

            def final(model, targets=targets, start=start, tip_true=tip_true):
                pol = control.projected_policy(model, arm.task, targets, arm.gain, arm.null_space_policy)
                traj = control.rollout(start, pol, ARM_N_STEPS, arm.dt)
                return (tip(traj) - tip_true).norm(dim=-1)[:, -1]

            models = {}
            for seeds in SETS:
                for s in seeds:
                    models[s] = learn_fig5(arm, sel, "learn a", train, None, seed=s)[0]
                singles = torch.stack([final(models[s]) for s in seeds])  # (6, 2)
                ok = (singles <= FIG5_CRITERION).sum(0).tolist()
                member_rows.append(
                    f"| {FIG5_LABEL[sel]} | {seeds.start}…{seeds.stop - 1} | {ok[0]}/6 | {ok[1]}/6 | "
                    f"{singles[:, 1].median():.3f} | {singles[:, 1].max():.3f} |"
                )
                for size in (3, 6):
                    d = final(ConstraintEnsemble(models[s] for s in list(seeds)[:size]))
                    marks = ["✓" if v <= FIG5_CRITERION else "✗" for v in d.tolist()]
                    rows.append(
                        f"| {FIG5_LABEL[sel]} | {seeds.start}…{seeds.start + size - 1} | {size} | "
                        f"{d[0]:.3f} {marks[0]} | {d[1]:.3f} {marks[1]} |"
                    )
                    print(f"{sel} seeds {seeds.start}+{size}: r* {d[0]:.3f} r′ {d[1]:.3f}", flush=True)
            # rows on the true u_ns (N pi) and on step 1's (seed 0), same row options
            u_ns = {"true u_ns": (train.N @ train.pi[..., None])[..., 0], "step 1's u~_ns": None}
            u_ns["step 1's u~_ns"] = models[0].null_space_component(train.X)
            null = torch.linalg.eigh(train.N).eigenvectors[..., -1]  # the true null direction
            for name, U_ns in u_ns.items():
                cos = (U_ns * null).sum(-1).abs() / U_ns.norm(dim=-1).clamp_min(1e-300)
                err = torch.arccos(cos.clamp(max=1.0)).median()
                for row_model in ("auto", "rbf"):
                    m = learn_paper(
                        train.X, train.U, null_space_component=U_ns, constraint_basis=50,
                        centres="kmeans", groups=train.traj, row_model=row_model,
                    )  # fmt: skip
                    d = final(m)
                    truth_rows.append(
                        f"| {FIG5_LABEL[sel]} | {name} | {err:.4f} | {row_model} | {d[0]:.3f} | {d[1]:.3f} |"
                    )
    text = f"""# Fig. 5, Algorithm 2: seed ensembles against single fits

Same data, start state and targets as `fig5.py`; "learn a" models with Fig. 5's options
(`ns_basis=100, constraint_basis=50, centres="kmeans", groups=traj`) and seeds 0…11, in two
disjoint sets of six. Distances: end effector at the end of the 50-step form (b) rollout, to
the true-constraint rollout (✓: ≤ {FIG5_CRITERION:.3f}, 2 % of the reach).
Made by `python experiments/ablations/fig5_ensemble.py` in {total.seconds:.0f} s ({machine()}).

## Ensembles (`tc.ConstraintEnsemble` of the set's first 3 or all 6 members)

| task space | seeds | members | r* final | r′ final |
|---|---|---|---|---|
{chr(10).join(rows)}

## The same members one by one

| task space | seeds | r* within | r′ within | r′ median | r′ worst |
|---|---|---|---|---|---|
{chr(10).join(member_rows)}

## Rows on the true u_ns

The "learn a" rows (Fig. 5's row options, seed 0) refitted on the true u_ns = Nπ of the training
states, and on step 1's u~_ns of the seed-0 model; "direction error": median angle (rad) between
u_ns and the true null direction on the training states; then the final distances as above.

| task space | u_ns | direction error | row_model | r* final | r′ final |
|---|---|---|---|---|---|
{chr(10).join(truth_rows)}
"""
    write("fig5_ensemble.md", text)


if __name__ == "__main__":
    main()
