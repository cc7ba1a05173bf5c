"""Table I of the paper (§IV-A): the 2-D toy with three null-space policies, 50 trials each.

Each trial draws a constraint angle, 150 training and 150 test points; the model is learnt with
the paper's settings (M = 16 RBFs on a 4x4 grid for both steps) and evaluated on the test
points. The three policies' 150 trials are learnt in one batched call (each variant: one call).
Writes ``experiments/results/table1.md``.

    python experiments/table1.py [--trials 50]
"""

from __future__ import annotations

import argparse
from types import SimpleNamespace

import torch
from _common import Timer, evaluate, fmt, g, machine, parse_args, state_dependent_data, warm_up, write

import torch_constraints as tc
from torch_constraints.systems import toy

PAPER = {  # Table I, x 1e-2: NNCE, NPPE, NPOE
    "linear": ("~1e-7", "~1e-9", "~1e-9"),
    "limit_cycle": ("0.08 ± 0.02", "0.001 ± 0.002", "0.001 ± 0.002"),
    "sinusoidal": ("5.26 ± 4.46", "0.011 ± 0.017", "0.014 ± 0.021"),
}


PAPER_METHOD = {"method": "paper"}  # Algorithm 2 as written (the default is method="joint")
REFINED = {"method": "paper", "refine": "eq10"}


def data(policy: str, trials: int, seed: int):
    train = toy.generate(policy, 150, trials=trials, seed=seed)
    return train, toy.generate(policy, 150, trials=trials, seed=seed + 1000, theta=train.theta)


def run(policy: str, trials: int, seed: int, **options):
    train, test = data(policy, trials, seed)
    with Timer() as t:
        model = tc.learn_constraints(train.X, train.U, **options)
    errors = evaluate(model, test)
    ok = (model.ranks == 1).float().mean().item()
    return errors, ok, t.seconds


def run_paper_settings(trials: int, **options):
    """The three policies' trials as one batch of independent problems (one call): per
    policy, the errors ``{name: (trials,)}`` and the correct-rank share; and the seconds."""
    sets = [data(p, trials, toy.POLICIES.index(p)) for p in toy.POLICIES]
    cat = lambda k, which: torch.cat([getattr(s[which], k) for s in sets])  # noqa: E731
    with Timer() as t:
        model = tc.learn_constraints(cat("X", 0), cat("U", 0), **options)
    test = SimpleNamespace(**{k: cat(k, 1) for k in ("X", "U", "u_ns", "u_ts", "N", "pi")})
    errors, ranks = evaluate(model, test), model.ranks
    out = {}
    for i, p in enumerate(toy.POLICIES):
        sl = slice(i * trials, (i + 1) * trials)
        out[p] = ({k: v[sl] for k, v in errors.items()}, (ranks[sl] == 1).float().mean().item())
    return out, t.seconds


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=50)
    args = parse_args(ap, argv, threads=2)
    warm_up()
    rows, all_ok, n_trials = [], [], 0
    # the three policies' trials in one call per setting: defaults, the paper's method, refined
    batched = {
        "defaults (M = 16)": {},
        "method = paper (M = 16)": PAPER_METHOD,
        "M = 16, paper + refine = eq10": REFINED,
    }
    configs = [(p, opts, label) for label, opts in batched.items() for p in toy.POLICIES]
    n_batched = len(configs)
    configs += [
        ("sinusoidal", {"ns_basis": 36}, "ns_basis = 36"),
        ("sinusoidal", {"ns_basis": "auto"}, "ns_basis = auto"),
        ("limit_cycle", {"objective": "eq10"}, "rows by eq. (10)"),
        ("limit_cycle", {"solver": "lbfgs"}, "solver = LBFGS"),
        ("sinusoidal", {"ns_basis": 49}, "ns_basis = 49"),
        ("sinusoidal", {"ns_basis": 25, **REFINED}, "ns_basis = 25, paper + refine = eq10"),
        ("sinusoidal", {"ns_basis": 49, **REFINED}, "ns_basis = 49, paper + refine = eq10"),
    ]
    # the refined larger bases on the data of the "ns_basis = 49" row (a paired comparison)
    seeds = {len(configs) - 2: 70, len(configs) - 1: 70}
    runs = {label: run_paper_settings(args.trials, **opts) for label, opts in batched.items()}
    ok_of = {label: [] for label in batched}
    for i, (policy, options, label) in enumerate(configs):
        # LBFGS solves one problem at a time (see the README): 10 trials keep this script short.
        trials = (
            args.trials if i < n_batched else min(args.trials, 10 if options.get("solver") == "lbfgs" else 50)
        )
        if i < n_batched:  # one call for the three policies: the seconds are shared out per trial
            out, total = runs[label]
            (errors, ok), seconds = out[policy], total * trials / (3 * args.trials)
            ok_of[label].append(ok)
            if i < 3:
                n_trials += trials
        else:
            # seeds of the variants as before the batched rows were added (i - 6)
            errors, ok, seconds = run(policy, trials, seed=seeds.get(i, 10 * (i - 6)), **options)
        paper = PAPER[policy] if i < 3 else ("", "", "")
        print(f"{policy:12s} {label:24s} NPPE {fmt(errors['NPPE'])}  rank ok {ok:.0%}  {seconds:.2f} s")
        rows.append(
            f"| {policy} | {label} | {fmt(errors['NNCE'])} | {paper[0]} | {fmt(errors['NPPE'])} | {paper[1]} "
            f"| {fmt(errors['NPOE'])} | {paper[2]} | {ok:.0%} | {seconds / trials * 1e3:.1f} |"
        )
    labels = list(batched)
    total, total_paper, total_refined = (runs[k][1] for k in labels)
    all_ok, paper_ok, refined_ok = (ok_of[k] for k in labels)
    # The same code on a state-dependent constraint: a(x) at the angle pi/3 + 0.6 x1 + 0.4 x2.
    sd_rows = []
    train, test = state_dependent_data()
    for ns in (16, 36, "auto"):
        with Timer() as t:
            model = tc.learn_constraints(train.X, train.U, ns_basis=ns)
        e = evaluate(model, test)
        ok = (model.ranks == 1).float().mean().item()
        print(f"state-dependent ns_basis={ns}: NPPE median {g(e['NPPE'].median())}, rank ok {ok:.0%}")
        sd_rows.append(
            f"| {ns} | {g(e['NPPE'].median())} | {g(e['NPPE'].max())} | {g(e['NNCE'].median())} "
            f"| {ok:.0%} | {t.seconds:.1f} |"
        )
    text = f"""# Table I — toy example (§IV-A)

Test-set errors ×10⁻², **mean ± s.d. (median)** over {args.trials} trials per policy (150 training,
150 test points each; a new constraint angle θ ~ U(0, π) per trial). "Paper" columns are the
paper's Table I (mean ± s.d.). Default options unless stated: `ns_basis=16`,
`constraint_basis=16` (4×4 grid), `method="joint"` (the paper's steps, then the constant
closed form where it explains the data), rows fitted by eq. (8) (the last refined by eq. 10),
rank by eq. (10), Levenberg–Marquardt. Made by `python experiments/table1.py` ({machine()}).

| π | setting | NNCE | paper | NPPE | paper | NPOE | paper | correct rank | ms / trial |
|---|---|---|---|---|---|---|---|---|---|
{chr(10).join(rows)}

The three default rows ({n_trials} trials) took **{total:.2f} s** in all (one batched call
of {n_trials} independent problems: the errors of one call per policy, to every digit printed
here), correct rank in **{sum(all_ok) / len(all_ok):.1%}** of them.
"ms / trial" is the wall time of the batched call divided by the number of trials.

"method = paper": Algorithm 2 as written (step 1 by eq. 6, rows by eq. 8, rank by eq. 10;
one call, **{total_paper:.2f} s**, correct rank in {sum(paper_ok) / len(paper_ok):.1%}).
"paper + refine = eq10" (`method="paper", refine="eq10"`, one call: **{total_refined:.2f} s**,
correct rank in {sum(refined_ok) / len(refined_ok):.1%}): the paper's steps 1–3, then every
problem whose constraint came out constant is refitted by eq. (10) minimised *jointly* over
ũ_ns (16 RBFs, 4 × 4; width and placement by leave-one-out eq. 10) and the constant Ã, in
closed form, at the rank step 3 chose. The default differs from it in reading the rank off
the predictability spectrum (held-out residuals of u on the state; `learn/constant.py`) and in
choosing the basis size too, not only the width. Where the closed form is exact (all 150
trials here) it is the fit and the paper's steps do not run, so the rows whose options only
change those steps under the default method ("rows by eq. (10)", "solver = LBFGS",
`ns_basis` 36 and 49) have the defaults' errors and about their time; `ns_basis = auto` still
runs step 1's size selection before the closed form.

## A state-dependent constraint, same code

2-D data (500 training, 500 test points, 20 trials) whose constraint direction turns with the
state, a(x) at the angle π/3 + 0.6 x₁ + 0.4 x₂, with the paper's linear null-space policy.
Errors **absolute** (not ×10⁻²); `constraint_basis=16`, the row model chosen by held-out eq. (10).

| ns_basis | NPPE median | NPPE max | NNCE median | correct rank | seconds (20 trials) |
|---|---|---|---|---|---|
{chr(10).join(sd_rows)}
"""
    write("table1.md", text)


if __name__ == "__main__":
    torch.set_default_dtype(torch.float64)
    main()
