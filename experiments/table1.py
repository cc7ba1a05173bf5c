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


REFINED = {"refine": "eq10"}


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
    configs = [(p, {}, "paper settings (M = 16)") for p in toy.POLICIES]
    configs += [(p, REFINED, "M = 16, refine = eq10") for p in toy.POLICIES]
    configs += [
        ("sinusoidal", {"ns_basis": 36}, "ns_basis = 36"),
        ("sinusoidal", {"ns_basis": "auto"}, "ns_basis = auto"),
        ("limit_cycle", {"objective": "eq10"}, "rows by eq. (10)"),
        ("limit_cycle", {"solver": "lbfgs"}, "solver = LBFGS"),
        ("sinusoidal", {"ns_basis": 49}, "ns_basis = 49"),
        ("sinusoidal", {"ns_basis": 25, **REFINED}, "ns_basis = 25, refine = eq10"),
        ("sinusoidal", {"ns_basis": 49, **REFINED}, "ns_basis = 49, refine = eq10"),
    ]
    # the refined larger bases on the data of the "ns_basis = 49" row (a paired comparison)
    seeds = {len(configs) - 2: 70, len(configs) - 1: 70}
    paper_runs, total = run_paper_settings(args.trials)
    refined_runs, total_refined = run_paper_settings(args.trials, **REFINED)
    refined_ok = []
    for i, (policy, options, label) in enumerate(configs):
        # LBFGS solves one problem at a time (see the README): 10 trials keep this script short.
        trials = args.trials if i < 6 else min(args.trials, 10 if options.get("solver") == "lbfgs" else 50)
        if i < 3:  # one call for the three policies: the seconds are shared out per trial
            (errors, ok), seconds = paper_runs[policy], total * trials / (3 * args.trials)
            all_ok.append(ok)
            n_trials += trials
        elif i < 6:
            (errors, ok), seconds = refined_runs[policy], total_refined * trials / (3 * args.trials)
            refined_ok.append(ok)
        else:
            # seeds of the variants as before the refine rows were added (i - 3)
            errors, ok, seconds = run(policy, trials, seed=seeds.get(i, 10 * (i - 3)), **options)
        paper = PAPER[policy] if i < 3 else ("", "", "")
        print(f"{policy:12s} {label:24s} NPPE {fmt(errors['NPPE'])}  rank ok {ok:.0%}  {seconds:.2f} s")
        rows.append(
            f"| {policy} | {label} | {fmt(errors['NNCE'])} | {paper[0]} | {fmt(errors['NPPE'])} | {paper[1]} "
            f"| {fmt(errors['NPOE'])} | {paper[2]} | {ok:.0%} | {seconds / trials * 1e3:.1f} |"
        )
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
`constraint_basis=16` (4×4 grid), rows fitted by eq. (8) (the last refined by eq. 10), rank by eq. (10),
Levenberg–Marquardt. Made by `python experiments/table1.py` ({machine()}).

| π | setting | NNCE | paper | NPPE | paper | NPOE | paper | correct rank | ms / trial |
|---|---|---|---|---|---|---|---|---|---|
{chr(10).join(rows)}

The three paper-setting rows ({n_trials} trials) took **{total:.2f} s** in all (one batched call
of {n_trials} independent problems: the errors of one call per policy, to every digit printed
here), correct rank in **{sum(all_ok) / len(all_ok):.1%}** of them.
"ms / trial" is the wall time of the batched call divided by the number of trials.

"refine = eq10" (`refine="eq10"`, also one call for the {n_trials} trials: **{total_refined:.2f} s**,
correct rank in {sum(refined_ok) / len(refined_ok):.1%}): the same steps 1–3, then every problem
whose constraint came out constant is refitted by eq. (10) minimised *jointly* over ũ_ns (still
16 RBFs, 4 × 4; width and edge-to-edge or cell-midpoint grid chosen by leave-one-out eq. 10) and
the constant Ã, in closed form, at the rank step 3 chose. Not Algorithm 2 as written (ũ_ns of
eq. 6 first, rows after), but the same model and the paper's own combined objective (§III-B).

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
