"""The KUKA iiwa wiping a tilted surface (issue 23): what the library's defaults learn today.

Per trial ``i`` (seeds: system and training ``i``, test ``100 + i`` on the same plane) 12
training and 12 test demonstrations of :class:`~torch_constraints.systems.wiping.WipingArm`
(rank 3, a 4-D null space); Algorithm 1 with the tool link's six Jacobian rows of the
``pybullet_data`` description as candidate rows, and Algorithm 2, library defaults apart from
``features=`` and ``groups=`` (the demonstrations). Also the diagnosis: the held-out share of
``N u`` that the state does not predict (leave-one-demonstration-out, the best RBF basis, as
Algorithm 1's subset reading measures it) with no rows (``E_0``), with the true rows ``W`` and
with the best subset of three Jacobian rows. Writes ``experiments/results/wiping.md``.

    python experiments/wiping.py [--trials 10]
"""

from __future__ import annotations

import argparse

import torch
from _common import Timer, g, machine, parse_args, write
from torch import Tensor

import torch_constraints as tc
from torch_constraints.learn.predict import KMEANS_SIZES, candidate_bases, loo_residuals
from torch_constraints.learn.refine import REFINE_WIDTHS
from torch_constraints.learn.subsets import SubsetRows
from torch_constraints.systems import robots
from torch_constraints.systems.wiping import WipingArm


def unpredictable_share(X, Un, Phi, Lam, groups) -> float:
    """Held-out residual share of ``N u`` (``A = Lam Phi``), the best candidate basis."""
    if Lam is None:
        V = Un
    else:
        A = Lam @ Phi
        V = ((torch.eye(A.shape[-1], dtype=A.dtype) - torch.linalg.pinv(A) @ A) @ Un[..., None])[..., 0]
    sizes = tuple(m for m in KMEANS_SIZES if m <= X.shape[1] // 3)
    total = float(Un.square().sum())
    return min(
        float(loo_residuals(beta, V, groups).square().sum()) / total
        for _, beta in candidate_bases(X, sizes, "auto", 0, REFINE_WIDTHS)
    )


def functional_shares(X, Un, Phi, Wt, groups) -> tuple[float, float]:
    """In the candidate-row coordinates ``v = Phi u`` (6-D tool twists), where the constraint
    is constant (``W v = b``): the least held-out share of the motion along the true task
    functionals (the rows of ``W``) and the largest along the null functionals (``ker W``), at
    the candidate basis whose largest null share is least. A constant reading in these
    coordinates can find ``W`` only where the first is clearly above the second."""
    V = (Phi @ Un[..., None])[..., 0]
    G = V[0].T @ V[0]
    Kn = torch.linalg.svd(Wt)[2][Wt.shape[0] :]

    def shares(C: Tensor, L: Tensor) -> Tensor:
        Lq = torch.linalg.qr(L.T)[0]
        return torch.linalg.eigvals(torch.linalg.solve(Lq.T @ G @ Lq, Lq.T @ C @ Lq)).real

    sizes = tuple(m for m in KMEANS_SIZES if m <= X.shape[1] // 3)
    best = None
    for _, beta in candidate_bases(X, sizes, "auto", 0, REFINE_WIDTHS):
        R = loo_residuals(beta, V, groups)[0]
        C = R.T @ R
        task, null = float(shares(C, Wt).min()), float(shares(C, Kn).max())
        if best is None or null < best[1]:
            best = (task, null)
    return best


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--trials", type=int, default=10)
    args = parse_args(ap, argv, threads=2)
    arm = WipingArm()
    trains = [arm.generate(seed=i) for i in range(args.trials)]
    tests = [arm.generate(seed=100 + i, plane=d.planes[0]) for i, d in enumerate(trains)]
    X = torch.stack([d.X for d in trains])
    U = torch.stack([d.U for d in trains])
    groups = trains[0].traj
    features = tc.JacobianRows(robots.urdf_file("kuka_iiwa"), "lbr_iiwa_link_7")
    lines = [
        "# KUKA iiwa wiping a tilted surface: the library's defaults today",
        "",
        f"{args.trials} trials, each 12 training and 12 test demonstrations of 40 steps "
        "(`torch_constraints.systems.wiping`, the `pybullet_data` KUKA LBR iiwa; true rank 3, a "
        "4-D null space); one batched call per algorithm, library defaults apart from "
        "`features=` (Algorithm 1: the tool link's six Jacobian rows) and `groups=` (the "
        f"demonstrations). NPPE (eq. 14) absolute, on the test demonstrations. Made by "
        f"`python experiments/wiping.py` ({machine()}).",
        "",
        "| algorithm | ranks (count) | correct | flagged ambiguous | wrong and not flagged "
        "| NPPE mean | NPPE median | s / fit |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, kw in (("Algorithm 1 (Jacobian rows)", dict(features=features)), ("Algorithm 2", {})):
        with Timer() as t:
            model = tc.learn_constraints(X, U, groups=groups, **kw)
        ranks = model.ranks
        e = torch.stack([tc.nppe(te.N, model[i].projection(te.X), te.pi, te.U) for i, te in enumerate(tests)])
        hist = ", ".join(f"{r}: {int((ranks == r).sum())}" for r in ranks.unique().tolist())
        ok = 100 * float((ranks == 3).double().mean())
        amb = model.train_info.ambiguous
        amb = torch.zeros_like(ranks, dtype=torch.bool) if amb is None else amb.cpu()
        silent = int(((ranks != 3) & ~amb).sum())
        lines.append(
            f"| {name} | {hist} | {ok:.0f}% | {int(amb.sum())} of {len(ranks)} | {silent} "
            f"| {g(e.mean())} | {g(e.median())} | {t.seconds / len(ranks):.1f} |"
        )
        print(lines[-1])
    lines += [
        "",
        "## Why: the state hardly predicts the null-space motion held out",
        "",
        "Held-out (leave-one-demonstration-out) share of the motion `N u` that the state does not "
        "predict, the best RBF basis (what Algorithm 1's subset reading compares): with no rows "
        "(`E_0`: the task motion plus the regression's error), with the true rows `W J(q)` "
        "(the regression's error on `u_ns` alone) and with the best three Jacobian rows "
        "(`SubsetRows`). The task motion is a small share of `u`, and `b` vanishes once a "
        "demonstration reaches its stand-off.",
        "",
        "The last two columns test a constant reading in the candidate-row coordinates instead, "
        "`v = J(q) u` (the tool twist), where the constraint is constant (`W v = b`): the least "
        "held-out share of the motion along the true task functionals (the rows of `W`) and the "
        "largest along the null ones (`ker W`), at the candidate basis whose largest null share is "
        "least. Such a reading can find `W` only where the first is clearly above the second.",
        "",
        "| trial | E_0 | E with the true rows | E, best 3 Jacobian rows | task share of Σ‖u‖² "
        "| twist: least task share | twist: largest null share |",
        "|---|---|---|---|---|---|---|",
    ]
    n_diag, n_clear = min(4, args.trials), 0
    for i, d in enumerate(trains[:n_diag]):
        Xi, Ui = d.X[None], d.U[None]
        scale = Ui.square().sum(-1).mean().sqrt()
        Un = Ui / scale
        Phi = features(d.X)[None]
        W = d.planes[0].weights()[None, None]
        sf = SubsetRows().fit(Xi, Un, Phi, groups, 6)
        task = float(d.u_ts.square().sum() / d.U.square().sum())
        t_sh, n_sh = functional_shares(Xi, Un, Phi, W[0, 0], groups)
        n_clear += t_sh >= 4 * n_sh  # the gap a clear reading needs (constant.null_dimension)
        lines.append(
            f"| {i} | {g(unpredictable_share(Xi, Un, Phi, None, groups))} | "
            f"{g(unpredictable_share(Xi, Un, Phi, W, groups))} | {g(sf.share[0, 3])} | {g(task)} "
            f"| {g(t_sh)} | {g(n_sh)} |"
        )
        print(lines[-1])
    lines += [
        "",
        "Reading: the regression's held-out error on the null-space motion (the middle column) is "
        "as large as the whole task motion (the last) or larger, so neither the subset reading nor "
        "a fitted selection can tell the task rows from the data by this test; the paper's fit "
        "(eq. 12 on step 1's u~_ns) meets eq. (6)'s ambiguity of a 4-D null space (issue 21). "
        "Nor does a constant reading of the tool twists: the task shares are at least 4× the null "
        f"shares (the gap a clear reading needs) in {n_clear} of {n_diag} trials. Part of the task "
        "motion is predictable from the state (b is a function of q within a demonstration and "
        "vanishes at the stand-off), and part of the null motion is not. "
        "Open: issue 23.",
    ]
    write("wiping.md", "\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
