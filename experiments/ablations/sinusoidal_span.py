"""Why the sinusoidal row of Table I misses the paper at M = 16: the 16-RBF span, not the solver.

Table I's sinusoidal trials (150 points, seed of table1.py) are learnt with the library at
several step-1 RBF widths, and the tilt of the learnt row is split into its source: the rotation
of the whole u~_ns field (``sum pi_n e_a / sum pi_n^2`` with ``e_a`` the part of u~_ns along the
true row ``a`` and ``pi_n`` the true null-space part of ``u``) against the row's own tilt.

Then the best any u~_ns in the same span can do for a constant row: eq. (10) minimised
*jointly* over u~_ns = W^T beta and N. For fixed N the inner minimum over u~_ns is the
least-squares fit of N u (eq. 10 = sum ||u~_ns - N u||^2, since N is an orthogonal projector),
so the joint minimum is N spanned by the bottom eigenvectors of U^T (I - H) U, H the hat matrix
of beta: a closed form, free of local minima and of eq. (6). Writes
``experiments/results/sinusoidal_span.md``.

    python experiments/ablations/sinusoidal_span.py
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

import torch_constraints as tc
from torch_constraints._ops import linear_solve
from torch_constraints.basis import RBFBasis
from torch_constraints.systems import toy

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # experiments/: the shared _common.py
from _common import (  # noqa: E402
    Timer,
    evaluate,
    g,
    learn_paper,
    machine,
    parse_args,
    state_dependent_data,
    warm_up,
    write,
)


def joint_eq10_projection(
    X: torch.Tensor, U: torch.Tensor, M: int, width: float, centres: str = "auto"
) -> torch.Tensor:
    """Constant rank-1 null-space projector ``(B, 2, 2)`` minimising eq. (10) jointly over
    ``u~_ns`` in the span of ``M`` RBFs (width factor ``width``) and ``N``."""
    beta = RBFBasis.fit(X, M, centres, width_scale=width)(X)
    G = beta.transpose(1, 2) @ beta
    G = G + 1e-10 * G.diagonal(dim1=-2, dim2=-1).sum(-1)[:, None, None] * torch.eye(M, dtype=G.dtype)
    resid = U - beta @ linear_solve(G, beta.transpose(1, 2) @ U)
    n = torch.linalg.eigh(resid.transpose(1, 2) @ resid)[1][..., 0]  # smoothest direction of u
    return n[:, :, None] * n[:, None, :]


def tilts(model: tc.LearnedConstraints, data) -> tuple[torch.Tensor, torch.Tensor]:
    """|row tilt| and |rotation of u~_ns| (rad) per trial, against the true constant row."""
    a = data.A[:, 0, 0]
    n = torch.stack([-a[:, 1], a[:, 0]], -1)
    pi_n = (data.U * n[:, None]).sum(-1)
    e_a = (model.null_space_component(data.X) * a[:, None]).sum(-1)
    rot = (pi_n * e_a).sum(-1) / pi_n.square().sum(-1)
    row = model.constraint(data.X)[:, 0, 0]
    return torch.asin((row * n).sum(-1).abs().clamp(max=1)), rot.abs()


def main(argv=None) -> None:
    parse_args(argparse.ArgumentParser(description=__doc__.splitlines()[0]), argv, threads=2)
    warm_up()
    train = toy.generate("sinusoidal", 150, trials=50, seed=toy.POLICIES.index("sinusoidal"))
    test = toy.generate("sinusoidal", 150, trials=50, seed=1002, theta=train.theta)
    ok = lambda m: f"{(m.ranks == 1).float().mean().item():.0%}"  # noqa: E731
    lib_rows = []
    for label, kw in [
        ("16, width auto (default)", {}),
        *[(f"16, width {w}", {"ns_width": w}) for w in (0.3, 0.35, 0.4, 0.5)],
        *[(f"{m}, width auto", {"ns_basis": m}) for m in (25, 36, 49)],
        ("16, refine = eq10", {"refine": "eq10"}),
        ("25, refine = eq10", {"ns_basis": 25, "refine": "eq10"}),
    ]:
        with Timer() as t:
            model = learn_paper(train.X, train.U, **kw)
        e = evaluate(model, test)["NPPE"] * 100
        row, rot = tilts(model, train)
        print(f"library ns_basis {label:26s} NPPE median {g(e.median())}  ({t.seconds:.1f} s)")
        lib_rows.append(
            f"| {label} | {g(e.median())} | {g(e.mean())} | {ok(model)} | {g(row.median())} "
            f"| {g(rot.median())} |"
        )
    joint_rows = []
    for M, w in [(16, 0.3), (16, 0.35), (16, 0.4), (16, 0.5), (16, 0.7), (25, 0.5), (36, 0.7)]:
        Nj = joint_eq10_projection(train.X, train.U, M, w)
        e = tc.nppe(test.N, Nj[:, None].expand_as(test.N), test.pi, test.U) * 100
        print(f"joint eq. (10), {M} RBFs, width {w}: NPPE median {g(e.median())}")
        joint_rows.append(f"| {M} | {w} | {g(e.median())} | {g(e.mean())} |")
    # The same 16 RBFs on the grid of cell midpoints (centres="cells"): bound and library.
    cell_rows = []
    for w in (0.35, 0.4, 0.45, 0.5):
        Nj = joint_eq10_projection(train.X, train.U, 16, w, "cells")
        e = tc.nppe(test.N, Nj[:, None].expand_as(test.N), test.pi, test.U) * 100
        cell_rows.append(f"| closed form (the bound), width {w} | {g(e.median())} | {g(e.mean())} | | |")
    for label, kw in [
        ("library, width auto", {}),
        *[(f"library, width {w}", {"ns_width": w}) for w in (0.4, 0.45)],
    ]:
        model = learn_paper(train.X, train.U, centres="cells", **kw)
        e = evaluate(model, test)["NPPE"] * 100
        print(f"cells, {label}: NPPE median {g(e.median())}")
        tilt = tilts(model, train)[0].median()
        cell_rows.append(f"| {label} | {g(e.median())} | {g(e.mean())} | {ok(model)} | {g(tilt)} |")
    sd_rows = []
    sd_train, sd_test = state_dependent_data()
    for ns in (16, 36):
        cells = []
        for centres in ("grid", "cells"):
            model = learn_paper(sd_train.X, sd_train.U, ns_basis=ns, centres=centres)
            e = tc.nppe(sd_test.N, model.projection(sd_test.X), sd_test.pi, sd_test.U)
            cells.append(f"{g(e.median())} ({ok(model)})")
        sd_rows.append(f"| {ns} | {' | '.join(cells)} |")
    # The closed form is no general replacement: it ignores eq. (6), which is near exact on
    # the smoother policies.
    other_rows = []
    for policy in toy.POLICIES:
        tr = toy.generate(policy, 150, trials=50, seed=toy.POLICIES.index(policy))
        te = toy.generate(policy, 150, trials=50, seed=1000 + toy.POLICIES.index(policy), theta=tr.theta)
        lib = evaluate(learn_paper(tr.X, tr.U), te)["NPPE"] * 100
        ref = evaluate(learn_paper(tr.X, tr.U, refine="eq10"), te)["NPPE"] * 100
        cells = []
        for w in (0.35, 1.0):
            Nj = joint_eq10_projection(tr.X, tr.U, 16, w)
            cells.append(g((tc.nppe(te.N, Nj[:, None].expand_as(te.N), te.pi, te.U) * 100).median()))
        other_rows.append(f"| {policy} | {g(lib.median())} | {' | '.join(cells)} | {g(ref.median())} |")
    text = f"""# Sinusoidal policy at M = 16: where the error comes from

Table I's sinusoidal trials (50 × 150 training points, 150 test points, seed of `table1.py`);
NPPE ×10⁻² on test data (the paper: 0.011 ± 0.017; the issue's target: median ≤ 0.5).
Made by `python experiments/ablations/sinusoidal_span.py` ({machine()}).

## The library, by step-1 basis

Width: factor × mean distance between the 4×4 grid's centres (`ns_width`; default `"auto"`
chooses among 0.35, 0.7, 1.4, 2.8 by held-out eq. 6). "row tilt": median angle (rad) between the
learnt and the true row; "u~_ns rotation": median rotation of the whole learnt u~_ns field
towards the row, `Σ π_n e_a / Σ π_n²` (true null-space part `π_n`, learnt u~_ns's part `e_a`
along the true row). The row follows the rotated field: its tilt is about the field's rotation.

| ns_basis | NPPE median | NPPE mean | correct rank | row tilt | u~_ns rotation |
|---|---|---|---|---|---|
{chr(10).join(lib_rows)}

## The best any u~_ns in the span can do (constant row)

Eq. (10) minimised jointly over u~_ns = Wᵀβ (the given RBFs) and a constant N, in closed form
(module docstring): no eq. (6), no local minima, no solver. With 16 RBFs it does not reach 0.5
at any of these widths either (best 0.55 at 0.35, the width step 1 picks); with 25 RBFs it is
below the paper. So at M = 16 the span of β, not eq. (6) or the row fit, is the limit.

| RBFs | width | NPPE median | NPPE mean |
|---|---|---|---|
{chr(10).join(joint_rows)}

## Where the 16 centres sit

The library's grid runs from edge to edge of the data's box (12 of 16 centres on its boundary,
half of their mass outside the data). The same 4 × 4 grid at the *midpoints* of 4 × 4 equal
cells (`centres="cells"`, spacing 0.5 instead of 0.67 on [−1, 1]) has a lower bound, and with
the right width the library goes below the issue's 0.5 at M = 16 — but only at a width picked
here by its test error; held-out eq. (6) (`ns_width="auto"`) does not pick it:

| cells, 16 RBFs | NPPE median | NPPE mean | correct rank | row tilt |
|---|---|---|---|---|
{chr(10).join(cell_rows)}

Nor is the placement free: on the toy constraint that turns with the state (`table1.py`'s
check, 20 trials, 500 points; NPPE absolute, median, correct-rank rate) the cells cost accuracy
and, at 16 RBFs, the rank:

| ns_basis | grid (default) | cells |
|---|---|---|
{chr(10).join(sd_rows)}

So the default stays the edge-to-edge grid; `centres="cells"` is an option.

## The closed form as a refit (`refine="eq10"`)

At one fixed width the closed form is no replacement for the library's method: on the two
smoother policies eq. (6) is near exact and the fixed-width closed form is far worse. Chosen per
problem — width among 14 factors from 0.3 to 8, edge-to-edge or cell-midpoint grid, by
*leave-one-out* eq. (10) — and run after steps 1–3 on the constant constraints they find, at
their rank (`refine="eq10"`; the library rows "refine = eq10" above), it is better on all
three policies (NPPE medians, same seeds; wide widths make the normalised basis nearly
polynomial, which the linear and limit-cycle fields want):

| policy | library (defaults) | closed form, 16 RBFs, width 0.35 | width 1.0 | library, refine = eq10 |
|---|---|---|---|---|
{chr(10).join(other_rows)}
"""
    write("sinusoidal_span.md", text)


if __name__ == "__main__":
    main()
