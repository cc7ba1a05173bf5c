"""The KUKA iiwa wiping a tilted surface (issue 23): what the library's defaults learn today.

Per trial ``i`` (seeds: system and training ``i``, test ``100 + i`` on the same plane) 12
training and 12 test demonstrations of :class:`~torch_constraints.systems.wiping.WipingArm`
(rank 3, a 4-D null space); Algorithm 1 with the tool link's six Jacobian rows of the
``pybullet_data`` description as candidate rows, and Algorithm 2, library defaults apart from
``features=`` and ``groups=`` (the demonstrations). Also the diagnosis: the held-out share of
``N u`` that the state does not predict (leave-one-demonstration-out, the best RBF basis, as
Algorithm 1's subset reading measures it) with no rows (``E_0``), with the true rows ``W`` and
with the best subset of three Jacobian rows. The replay: per trial ``REPLAYS`` unseen wiping
circles (new centre and radius) on the trial's surface moved along its normal, from the moved
surface's home pose, through the learnt constraint (forms (a) and (b) of
:mod:`torch_constraints.control`) and through the true one. The demo's other setting: one
surface per demonstration, each demonstration its own problem (12 in one batched call), the
learnt normals against the true ones. Writes ``experiments/results/wiping.md`` and
``wiping.png``.

    python experiments/wiping.py [--trials 10]
"""

from __future__ import annotations

import argparse
import math

import matplotlib
import torch
from _common import Timer, g, machine, parse_args, result_path, write
from torch import Tensor

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import torch_constraints as tc
from torch_constraints import control
from torch_constraints.learn.predict import KMEANS_SIZES, candidate_bases, loo_residuals
from torch_constraints.learn.refine import REFINE_WIDTHS
from torch_constraints.learn.subsets import SubsetRows
from torch_constraints.systems import robots
from torch_constraints.systems.wiping import Plane, WipingArm, surface_normal

#: replay (issue 23): circles per trial, steps and gain; acceptance bounds (metres)
REPLAYS, REPLAY_STEPS, REPLAY_GAIN, DT = 3, 40, 2.0, 0.05
ON_PLANE, END_CLOSE, NORMAL_DEG = 0.005, 0.01, 2.0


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


def replay_surfaces(arm: WipingArm, plane: Plane, i: int) -> list[tuple[Plane, Tensor]]:
    """Trial ``i``'s unseen circles: the surface moved within ±2 cm along its normal, a new
    circle (centre within ±4 cm, radius 5–10 cm), and the moved surface's home pose."""
    gen = torch.Generator().manual_seed(200 + i)

    def u(k: int) -> Tensor:
        return torch.rand(k, generator=gen, dtype=torch.float64)

    out = []
    for _ in range(REPLAYS):
        off, centre, radius = (
            float(0.02 * (2 * u(1) - 1)),
            (0.04 * (2 * u(2) - 1)).tolist(),
            float(0.05 + 0.05 * u(1)),
        )
        moved = plane.moved(off, centre, radius)
        out.append((moved, arm.home(moved)))
    return out


def replay(arm: WipingArm, plane: Plane, home: Tensor, form: str, model) -> Tensor:
    """Tool positions ``(REPLAY_STEPS + 1, 3)`` of one replay from ``home``: form (a)
    (``model``: a selection, an Algorithm 1 model or ``W``) or (b) (``model``: a projection)."""
    task, pi = arm.task_fn(plane), arm.null_policy_fn(plane, home)
    zero = torch.zeros(6, dtype=torch.float64)
    policy = control.selection_policy if form == "a" else control.projected_policy
    q = control.rollout(home, policy(model, task, zero, REPLAY_GAIN, pi), REPLAY_STEPS, DT)[0]
    return arm.tool(q)[0]


def learnt_normal(arm: WipingArm, model, X: Tensor) -> Tensor:
    """The surface normal ``(3,)`` that a single-problem ``model`` learnt at states ``X`` (``nan``
    at rank 0): per state its rows' :func:`surface_normal` (Algorithm 2: ``A~ J^+``), then the
    principal direction of those."""
    if model.rank == 0:
        return torch.full((3,), math.nan, dtype=torch.float64)
    Lam = (
        model.selection(X)
        if model.algorithm == 1
        else model.constraint(X) @ torch.linalg.pinv(arm.tool(X)[2])
    )
    n = surface_normal(Lam)
    return torch.linalg.eigh(n.T @ n)[1][:, -1]


def angle_deg(a: Tensor, n: Tensor) -> float:
    return math.degrees(math.acos(min(1.0, abs(float(a @ n))))) if bool(torch.isfinite(a).all()) else math.nan


def replay_rows(arm, trains, models) -> tuple[list[str], dict]:
    """The replay table's rows and trial 0's paths (for the figure)."""
    stats = {f"{name} ({form})": [] for name, _, form in models}
    paths = {}
    for i, d in enumerate(trains):
        for k, (plane, home) in enumerate(replay_surfaces(arm, d.planes[0], i)):
            true = replay(arm, plane, home, "a", plane.weights())
            if i == 0 and k == 0:
                paths["true"], paths["plane"] = true, plane
            for name, model, form in models:
                p = replay(arm, plane, home, form, model[i])
                off = float(((p - plane.point) @ plane.normal).abs().max())
                end = float((p[-1] - true[-1]).norm())
                stats[f"{name} ({form})"].append((off, end))
                if i == 0 and k == 0:
                    paths[f"{name} ({form})"] = p
    rows = []
    for name, _, form in models:
        off, end = torch.tensor(stats[f"{name} ({form})"]).T
        ok = (off <= ON_PLANE) & (end <= END_CLOSE)
        rows.append(
            f"| {name} | ({form}) | {int((off <= ON_PLANE).sum())} / {len(off)} | {g(off.median() * 1e3)} "
            f"| {int((end <= END_CLOSE).sum())} / {len(end)} | {g(end.median() * 1e3)} "
            f"| {int(ok.sum())} / {len(ok)} |"
        )
        print(rows[-1], flush=True)
    return rows, paths


def per_demo_rows(arm, features, trials: int) -> list[str]:
    """One surface per demonstration, each demonstration its own problem (12 in one call per
    trial): ranks and the learnt normals' angles to the true ones."""
    rows = []
    for name, kw in (("Algorithm 1 (Jacobian rows)", dict(features=features)), ("Algorithm 2", {})):
        ranks, angles, flags, secs = [], [], 0, 0.0
        for i in range(trials):
            d = arm.generate(seed=300 + i, per_demo_planes=True)
            T = len(d.planes)
            X, U = d.X.view(T, -1, 7), d.U.view(T, -1, 7)
            with Timer() as t:
                model = tc.learn_constraints(X, U, **kw)
            secs += t.seconds
            ranks += model.ranks.tolist()
            amb = model.train_info.ambiguous
            flags += 0 if amb is None else int(amb.sum())
            angles += [
                angle_deg(learnt_normal(arm, model[j], X[j]), p.normal) for j, p in enumerate(d.planes)
            ]
        ranks, angles = torch.tensor(ranks), torch.tensor(angles)
        hist = ", ".join(f"{r}: {int((ranks == r).sum())}" for r in ranks.unique().tolist())
        close = int((angles <= NORMAL_DEG).sum())  # nan (rank 0) is not close
        rows.append(
            f"| {name} | {hist} | {flags} of {len(ranks)} | {close} / {len(angles)} "
            f"| {g(angles.nanmedian())} | {secs / trials:.1f} |"
        )
        print(rows[-1], flush=True)
    return rows


def figure(paths: dict, names: list[str]) -> None:
    """Trial 0's first replay: tool paths in 3-D over the moved surface."""
    plane = paths["plane"]
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    s = torch.linspace(-0.14, 0.14, 8, dtype=torch.float64)
    a, b = torch.meshgrid(s, s, indexing="ij")
    P = plane.point + a[..., None] * plane.e1 + b[..., None] * plane.e2
    ax.plot_surface(*P.unbind(-1), alpha=0.15, color="grey")
    ax.plot(*paths["true"].T, "k-", lw=2.5, label="true constraint")
    for name, style in zip(names, ("b--", "r:", "g-."), strict=False):
        ax.plot(*paths[name].T, style, lw=1.5, label=name)
    ax.scatter(*paths["true"][0], color="k", s=20)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.legend(fontsize=8, loc="upper left")
    ax.set_title("KUKA iiwa, trial 0: replay of an unseen wiping circle on the moved surface", fontsize=10)
    fig.tight_layout()
    png = result_path("wiping.png")
    fig.savefig(png, dpi=110)
    print(f"wrote {png}")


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
        "| NPPE mean | NPPE median | learnt normal, median error (°) | s / fit |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    models = []
    for name, kw in (("Algorithm 1 (Jacobian rows)", dict(features=features)), ("Algorithm 2", {})):
        with Timer() as t:
            model = tc.learn_constraints(X, U, groups=groups, **kw)
        models.append((name, model))
        ranks = model.ranks
        e = torch.stack([tc.nppe(te.N, model[i].projection(te.X), te.pi, te.U) for i, te in enumerate(tests)])
        hist = ", ".join(f"{r}: {int((ranks == r).sum())}" for r in ranks.unique().tolist())
        ok = 100 * float((ranks == 3).double().mean())
        amb = model.train_info.ambiguous
        amb = torch.zeros_like(ranks, dtype=torch.bool) if amb is None else amb.cpu()
        silent = int(((ranks != 3) & ~amb).sum())
        ang = torch.tensor(
            [angle_deg(learnt_normal(arm, model[i], d.X), d.planes[0].normal) for i, d in enumerate(trains)]
        )
        lines.append(
            f"| {name} | {hist} | {ok:.0f}% | {int(amb.sum())} of {len(ranks)} | {silent} "
            f"| {g(e.mean())} | {g(e.median())} | {g(ang.nanmedian())} | {t.seconds / len(ranks):.1f} |"
        )
        print(lines[-1])
    # a control, not the acceptance: Algorithm 1 handed the true u_ns (step 1 left out)
    U_ns = torch.stack([d.u_ns for d in trains])
    oracle = tc.learn_constraints(X, U, groups=groups, features=features, null_space_component=U_ns)
    (n1, m1), (n2, m2) = models
    replays = [
        (n1, m1, "a"), (n1, m1, "b"), (n2, m2, "b"),
        ("Algorithm 1 given the true u_ns (a control)", oracle, "a"),
    ]  # fmt: skip
    rows, paths = replay_rows(arm, trains, replays)
    lines += [
        "",
        "The learnt normal: per state, the normal that the learnt rows constrain (`systems.wiping."
        "surface_normal` of `Lam~`, or of `A~ J^+` for Algorithm 2), their principal direction, "
        "and its angle to the true normal; the median over the trials.",
        "",
        "## Replay of unseen wiping circles",
        "",
        f"Per trial {REPLAYS} circles the demonstrations did not show (centre within ±4 cm, radius "
        "5–10 cm) on the trial's surface moved within ±2 cm along its normal, "
        f"{REPLAY_STEPS} steps of {DT} s from the moved surface's home pose, task gain "
        f"{REPLAY_GAIN}: the learnt constraint with the control forms of `torch_constraints."
        "control` (form (a): `b′` in the learnt selection's coordinates; form (b): the full "
        "tool-twist command `J⁺ K e` through `I − Ñ`) against the true constraint "
        f"(`A⁺b′ + Nπ′`). Acceptance: the tool within {ON_PLANE * 1e3:g} mm of the moved "
        f"surface all along, and its end within {END_CLOSE * 1e2:g} cm of the true roll-out's, "
        "in ≥ 95 % of roll-outs. The last row hands Algorithm 1 the true u_ns (a control of the "
        "replay, not the library's result).",
        "",
        "| model | form | on the surface (≤ 5 mm) | max distance, median (mm) | end ≤ 1 cm of true "
        "| end distance, median (mm) | both |",
        "|---|---|---|---|---|---|---|",
        *rows,
        "",
        "![replay](wiping.png)",
        "",
        "## One surface per demonstration",
        "",
        "The demo's other setting: each demonstration on its own surface (roll and pitch within "
        "±30°, its own wiping centre), learnt as its own problem (40 points), the 12 of a trial in "
        f"one batched call; {args.trials} trials (seeds 300 + i). Acceptance: the learnt normal "
        f"within {NORMAL_DEG:g}° of the true one in ≥ 95 % of demonstrations (rank 0: no normal).",
        "",
        "| algorithm | ranks (count) | flagged ambiguous | normal within 2° "
        "| angle, median over rank ≥ 1 (°) | s / call (12 problems) |",
        "|---|---|---|---|---|---|",
        *per_demo_rows(arm, features, args.trials),
        "",
        "Reading: one demonstration alone never shows two task motions at one state — the "
        "method's identifying assumption (§III: b varies across the observations at a state) — "
        "so what the state predicts held out is the whole motion, and the reading is a null "
        "space of every direction or close to it (rank 0: no normal to compare).",
    ]
    figure(paths, [f"{n1} (a)", f"{n2} (b)", f"{replays[-1][0]} (a)"])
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
