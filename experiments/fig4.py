"""Fig. 4 of the paper (§IV-A): limit-cycle toy, errors against the number of training points
and against the noise level in the observed actions (mean ± s.d. over 50 trials).

Writes ``experiments/results/fig4.png`` and ``experiments/results/fig4.md``.

    python experiments/fig4.py [--trials 50]
"""

from __future__ import annotations

import argparse

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import torch  # noqa: E402
from _common import Timer, evaluate, g, machine, parse_args, result_path, warm_up, write  # noqa: E402

import torch_constraints as tc  # noqa: E402
from torch_constraints.systems import toy  # noqa: E402

SIZES = (16, 20, 30, 50, 100, 150, 250)
NOISE = (0.0, 0.01, 0.02, 0.05, 0.1, 0.2)
METRICS = ("NNCE", "NPPE", "NPOE")


def trial_errors(n: int, noise: float, trials: int, seed: int) -> dict[str, torch.Tensor]:
    train = toy.generate("limit_cycle", n, trials=trials, seed=seed, noise=noise)
    test = toy.generate("limit_cycle", 150, trials=trials, seed=seed + 1, theta=train.theta)
    model = tc.learn_constraints(train.X, train.U)  # M = 16 for both steps
    errors = evaluate(model, test)
    errors["rank"] = (model.ranks == 1).double()
    return errors


def band(ax, x, errs, label, color):
    e = errs * 100
    m, s = e.mean(1), e.std(1)
    ax.plot(x, m, "-o", color=color, label=label, ms=3)
    ax.fill_between(x, torch.clamp(m - s, min=m * 1e-2), m + s, color=color, alpha=0.2)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=50)
    args = parse_args(ap, argv, threads=1)
    warm_up()
    with Timer() as t:
        by_n = [trial_errors(n, 0.0, args.trials, 100 + i) for i, n in enumerate(SIZES)]
        by_noise = [trial_errors(150, s, args.trials, 200 + i) for i, s in enumerate(NOISE)]
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    colors = {"NNCE": "tab:blue", "NPPE": "tab:red", "NPOE": "tab:green"}
    for ax, runs, x, xlabel in (
        (axes[0], by_n, list(SIZES), "number of training points N"),
        (axes[1], by_noise, [100 * s for s in NOISE], "noise (% of the std of U)"),
    ):
        for k in METRICS:
            band(ax, x, torch.stack([r[k] for r in runs]), k, colors[k])
        ax.set_yscale("log")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("error ×10⁻²")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
    axes[0].set_title("limit cycle: errors vs N (noise-free)")
    axes[1].set_title("limit cycle: errors vs noise (N = 150)")
    fig.tight_layout()
    png = result_path("fig4.png")
    fig.savefig(png, dpi=120)
    print(f"wrote {png}")

    def rows(runs, labels):
        out = []
        for lab, r in zip(labels, runs, strict=True):
            cells = " | ".join(f"{g(r[k].mean() * 100)} ± {g(r[k].std() * 100)}" for k in METRICS)
            out.append(f"| {lab} | {cells} | {r['rank'].mean():.0%} |")
        return "\n".join(out)

    text = f"""# Fig. 4 — limit cycle: errors vs number of points and vs noise

![fig4](fig4.png)

Test errors ×10⁻² (150 clean test points), mean ± s.d. over {args.trials} trials. The paper's
Fig. 4 shows errors falling with N (≈10⁻³ already below N = 50) and rising with the noise level,
with NPPE < 10⁻² up to 5 % noise.
M = 16 RBFs (4×4 grid) for both steps, as in the paper; the paper's sweep starts at N = 5, ours
at N = 16 (the library refuses fewer points than basis functions). Noise: Gaussian, standard
deviation a fraction of the per-dimension standard deviation of U; ground truth stays clean.
Made by `python experiments/fig4.py` in {t.seconds:.1f} s ({machine()}).

## Against N (noise-free)

| N | NNCE | NPPE | NPOE | correct rank |
|---|---|---|---|---|
{rows(by_n, SIZES)}

## Against noise (N = 150)

| noise | NNCE | NPPE | NPOE | correct rank |
|---|---|---|---|---|
{rows(by_noise, [f"{100 * s:g} %" for s in NOISE])}
"""
    write("fig4.md", text)


if __name__ == "__main__":
    main()
