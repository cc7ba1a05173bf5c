"""``refine="eq10"`` against noise: Table I's limit-cycle and sinusoidal toys with Gaussian noise
on U (a fraction of its standard deviation, as in Fig. 4), 50 trials of 150 points per level,
learnt with and without the joint refit of eq. (10). Writes ``experiments/results/refine_noise.md``.

    python experiments/ablations/refine_noise.py
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

import torch_constraints as tc
from torch_constraints.systems import toy

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # experiments/: the shared _common.py
from _common import Timer, g, learn_paper, machine, parse_args, warm_up, write  # noqa: E402

NOISE = (0.0, 0.01, 0.02, 0.05, 0.1, 0.2)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=50)
    args = parse_args(ap, argv, threads=2)
    warm_up()
    rows, better = [], {}
    with Timer() as total:
        for policy in ("limit_cycle", "sinusoidal"):
            for noise in NOISE:
                train = toy.generate(policy, 150, trials=args.trials, seed=5, noise=noise)
                test = toy.generate(policy, 150, trials=args.trials, seed=6, theta=train.theta)  # noise-free
                cells, medians = [], []
                for refine in ("none", "eq10"):
                    model = learn_paper(train.X, train.U, refine=refine)
                    e = tc.nppe(test.N, model.projection(test.X), test.pi, test.U) * 100
                    ok = (model.ranks == 1).double().mean().item()
                    cells.append(f"{g(e.median())} | {g(e.mean())} | {ok:.0%}")
                    medians.append(e.median().item())
                print(f"{policy:12s} noise {noise:4.0%}: {' || '.join(cells)}", flush=True)
                rows.append(f"| {policy} | {noise:.0%} | {' | '.join(cells)} |")
                better.setdefault(policy, []).append((noise, medians[1] < medians[0]))
    summary = "; ".join(
        f"{p} "
        + (", ".join(f"{n:.0%}" for n, b in v if b) or "none")
        + " (of "
        + ", ".join(f"{n:.0%}" for n, _ in v)
        + ")"
        for p, v in better.items()
    )
    text = f"""# The joint refit of eq. (10) against noise

Table I's toy (150 training points, noise-free test points, a new constraint angle per trial,
{args.trials} trials per row, training seed 5, test seed 6), Gaussian noise on U of the given
fraction of its standard deviation (as in Fig. 4). Test NPPE ×10⁻² (median, mean) and the
correct-rank rate, with the defaults (Algorithm 2 as written) and with `refine="eq10"` (the rank
is the same: the refit keeps step 3's). Made by `python experiments/ablations/refine_noise.py` in
{total.seconds:.0f} s ({machine()}).

| π | noise | default: NPPE median | mean | rank | refine = eq10: NPPE median | mean | rank |
|---|---|---|---|---|---|---|---|
{chr(10).join(rows)}

Noise levels at which the refit has the lower median: {summary}.
"""
    write("refine_noise.md", text)


if __name__ == "__main__":
    torch.set_default_dtype(torch.float64)
    main()
