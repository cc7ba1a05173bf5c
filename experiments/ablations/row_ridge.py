"""Algorithm 2 on the planar arm with a ridge on the state-dependent rows: accuracy and stability.

On the first trials of Table II (same data and seeds as ``table2.py``), step 1 is learnt once per
batch and the "learn a" rows (Algorithm 2, M = 50) are fitted with ``row_ridge`` 0 (the library
default, Table II), 1e-4, 1e-3 and ``"auto"`` (per problem 0 or 1e-4, by held-out eq. 10);
then the same ridges on the toy constraint that turns with
the state (``table1.py``'s check). Stability: each fit is repeated from u~_ns × (1 + 1e-12 ξ)
(ξ standard normal, seeded) — a change at the rounding level — and the relative change of the
trial's NPPE is reported. Writes ``experiments/results/row_ridge.md``.

    python experiments/ablations/row_ridge.py [--trials 10]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

import torch_constraints as tc
from torch_constraints.systems import toy

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # experiments/: the shared _common.py
from _common import (
    ARM_GROUPS,  # noqa: E402
    TABLE2_LABEL,
    TABLE2_PAPER_NPPE_MEAN,
    Timer,
    fmt,
    g,
    learn_paper,
    machine,
    parse_args,
    state_dependent_data,
    table2_sets,
    warm_up,
    write,
)

RIDGES = (0.0, 1e-4, 1e-3, "auto")
EPS = 1e-12


def lab(ridge) -> str:
    return ridge if isinstance(ridge, str) else f"{ridge:g}"


def picks(model: tc.LearnedConstraints) -> str:
    """How many problems ``row_ridge="auto"`` gave a ridge (``-`` for a fixed ridge)."""
    r = model.train_info.row_ridge
    return f"{int((r > 0).sum())}/{r.numel()}"


def noisy_toy(noise: float = 0.05, trials: int = 6) -> list[str]:
    """Held-out eq. (10) against test NPPE for the ridge, state-dependent rows forced, on noisy
    limit-cycle toy data (a constant true constraint): u~_ns is learnt on all training points,
    the rows on 80 % of them, eq. (10) is taken on the other 20 % (the criterion of "auto")."""
    tr = toy.generate("limit_cycle", 150, trials=trials, seed=4, noise=noise)
    te = toy.generate("limit_cycle", 150, trials=trials, seed=5, theta=tr.theta)
    U_ns = learn_paper(tr.X, tr.U, max_rank=0).null_space_component(tr.X)
    fit, val = torch.arange(150) % 5 != 0, torch.arange(150) % 5 == 0
    out = {}
    for ridge in (0.0, 1e-4):
        m = learn_paper(
            tr.X[:, fit], tr.U[:, fit], null_space_component=U_ns[:, fit], row_model="rbf", row_ridge=ridge
        )
        Uv, Nv = tr.U[:, val], m.projection(tr.X[:, val])
        held = tc.objectives.eq10(U_ns[:, val], Uv - U_ns[:, val], Nv)
        out[ridge] = (held, tc.nppe(te.N, m.projection(te.X), te.pi, te.U))
    (h0, e0), (h1, e1) = out[0.0], out[1e-4]
    return [
        f"| {noise:g} | {trials} | {int((h1 < h0).sum())} | {int((e1 < e0).sum())} "
        f"| {g(h0.median())} / {g(h1.median())} | {g(e0.median())} / {g(e1.median())} |"
    ]


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=10)
    args = parse_args(ap, argv, threads=2)
    warm_up()
    rows = []
    with Timer() as total:
        for sel, train, test in table2_sets(args.trials):
            ns = learn_paper(train.X, train.U, ns_basis=100, centres="kmeans", max_rank=0, groups=ARM_GROUPS)
            U_ns = ns.null_space_component(train.X)
            noise = torch.randn(U_ns.shape, generator=torch.Generator().manual_seed(0), dtype=U_ns.dtype)
            for ridge in RIDGES:
                fits = []
                for u in (U_ns, U_ns * (1 + EPS * noise)):
                    opts = dict(
                        null_space_component=u, centres="kmeans", groups=ARM_GROUPS, constraint_basis=50
                    )
                    with Timer() as t:
                        model = learn_paper(train.X, train.U, row_ridge=ridge, **opts)
                    fits.append((model, t.seconds))
                (m0, secs), (m1, _) = fits
                e0 = tc.nppe(test.N, m0.projection(test.X), test.pi, test.U)
                e1 = tc.nppe(test.N, m1.projection(test.X), test.pi, test.U)
                change = ((e1 - e0).abs() / e0).median()
                ok = (m0.ranks == 2).double().mean()
                med = 100 * e0.median()
                bound = 2 * TABLE2_PAPER_NPPE_MEAN[sel][0]
                pick = picks(m0) if ridge == "auto" else "–"
                print(f"{sel} row_ridge {lab(ridge)}: NPPE {fmt(e0)}, change {g(change)}", flush=True)
                rows.append(
                    f"| {TABLE2_LABEL[sel]} | {lab(ridge)} | {fmt(e0)} "
                    f"| {'✓' if med <= bound else '✗'} {bound:.3g} | {ok:.0%} | {g(change)} "
                    f"| {g((e1 - e0).abs().max() * 100)} "
                    f"| {secs / args.trials:.1f} | {pick} |"
                )
        # The toy constraint that turns with the state (table1.py's check, same data).
        toy_rows = []
        tr, te = state_dependent_data()
        for ridge in RIDGES:
            model = learn_paper(tr.X, tr.U, ns_basis=36, row_ridge=ridge)
            e = tc.nppe(te.N, model.projection(te.X), te.pi, te.U)
            counts = torch.bincount(model.ranks, minlength=3).tolist()
            ranks = ", ".join(f"rank {k}: {c}" for k, c in enumerate(counts) if c)
            pick = picks(model) if ridge == "auto" else "–"
            print(f"state-dependent toy, row_ridge {lab(ridge)}: NPPE median {g(e.median())}, ranks {ranks}")
            toy_rows.append(f"| {lab(ridge)} | {g(e.median())} | {g(e.max())} | {ranks} | {pick} |")
        noisy_rows = noisy_toy(0.05) + noisy_toy(0.1)
    cmd = f"python experiments/ablations/row_ridge.py --trials {args.trials}"
    text = f"""# Algorithm 2 on the planar arm: a ridge on the state-dependent rows

The first {args.trials} trials of Table II per task space (`table2.py`'s data and seeds; Table II
has 50), step 1 learnt once (100 k-means RBFs), then the "learn a" rows (Algorithm 2, M = 50,
`row_model="auto"`) with `row_ridge` r: the penalty `r N Σ‖W − mean W‖²` on the RBF weights of
state-dependent row angles (pulling them towards a constant; 0 is the library's default). NPPE
×10⁻² on the test trajectories, mean ± s.d. (median); "≤ 2× paper": Table II's bound on the
median. "change": median over trials of |NPPE′ − NPPE| / NPPE, where NPPE′ is the same fit from
u~_ns × (1 + 10⁻¹² ξ) — a rounding-level change; "max Δ": the largest |NPPE′ − NPPE| (×10⁻²);
"ridged": trials where `row_ridge="auto"` chose 1e-4 over 0 (by held-out eq. 10 of the
state-dependent row models, on the split that picks the row model).
Made by `{cmd}` in {total.seconds:.0f} s ({machine()}).

| constraint | row_ridge | NPPE | ≤ 2× paper | correct rank | change | max Δ | s/trial (rows) | ridged |
|---|---|---|---|---|---|---|---|---|
{chr(10).join(rows)}

The same ridges on the toy constraint that turns with the state (`table1.py`'s check: a(x) at
the angle π/3 + 0.6 x₁ + 0.4 x₂, 500 points, 20 trials, `ns_basis=36`; NPPE absolute, true rank 1):

| row_ridge | NPPE median | NPPE max | ranks (trials) | ridged |
|---|---|---|---|---|
{chr(10).join(toy_rows)}

So a fixed ridge is no default: it helps the arm's Algorithm 2 rows on these trials, but it
stops a row that turns fast from turning, and there the rank comes out wrong. It does not make
every arm trial stable at the rounding level either (see "max Δ"). `row_ridge="auto"` (0 or 1e-4
per problem, by held-out eq. 10) keeps the turning toy row (0 of 20 ridged) and recovers part of
the arm's gain — means 7.6 → 7.1, 1.33 → 1.26, 10 → 6.99, medians 5.12 / 0.44 / 3.0 — at 0.7–1.7×
the time of the unridged rows, but not all of it: held-out eq. (10) is a weak judge of the
ridge, because the smooth errors of u~_ns that unridged rows follow are the same at held-out
points (the table below). And the choice is itself unstable at the
rounding level ((x, z): max Δ 19.2). It stays an option; the default is unchanged (Table II).

Why held-out eq. (10) misjudges the ridge, on a constraint known to be constant (noisy
limit-cycle toy, 150 points, rows forced state-dependent, `row_model="rbf"`; u~_ns learnt on all
points, rows on 80 %, eq. (10) on the other 20 %; counts: trials where it is lower with the ridge
1e-4; medians without / with it):

| noise | trials | held-out eq. 10 lower | test NPPE lower | held-out eq. 10 (0 / 1e-4) | NPPE (0 / 1e-4) |
|---|---|---|---|---|---|
{chr(10).join(noisy_rows)}
"""
    write("row_ridge.md", text)


if __name__ == "__main__":
    main()
