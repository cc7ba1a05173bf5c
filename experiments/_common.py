"""Shared helpers of the experiment scripts: evaluation on test data and Markdown output."""

from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path

import torch

import torch_constraints as tc

RESULTS = Path(__file__).resolve().parent / "results"


def evaluate(model: tc.LearnedConstraints, test) -> dict[str, torch.Tensor]:
    """NNCE, NPPE, NPOE (eq. 14–16) of a (batched) model on test data with ground truth."""
    N_learnt = model.projection(test.X)
    return {
        "NNCE": tc.nnce(test.u_ns, model.null_space_component(test.X), test.U),
        "NPPE": tc.nppe(test.N, N_learnt, test.pi, test.U),
        "NPOE": tc.npoe(N_learnt, test.u_ns, test.u_ts, test.U),
    }


def fmt(x: torch.Tensor, scale: float = 100.0) -> str:
    """``mean ± s.d. (median)`` of ``x * scale`` in compact notation."""
    x = x.double() * scale
    return f"{g(x.mean())} ± {g(x.std())} ({g(x.median())})"


def g(v) -> str:
    v = float(v)
    if v == 0 or 1e-3 <= abs(v) < 1e3:
        return f"{v:.3g}"
    return f"{v:.2e}"


class Timer:
    def __enter__(self):
        self.t0 = time.perf_counter()
        return self

    def __exit__(self, *exc):
        self.seconds = time.perf_counter() - self.t0


def machine() -> str:
    """The platform a results file was made on. The CPU's vector extension is named because
    torch's kernels (and so the rounding) depend on it: chaotic fits (``fig5_sensitivity.md``)
    can differ between an AVX2 and an AVX-512 machine at the same seed and thread count."""
    cpu = platform.processor() or platform.machine()
    simd = torch.backends.cpu.get_cpu_capability()
    return f"{cpu} {simd}, {torch.get_num_threads()} torch threads, torch {torch.__version__}"


def write(name: str, text: str) -> Path:
    RESULTS.mkdir(parents=True, exist_ok=True)
    path = RESULTS / name
    path.write_text(text)
    print(f"wrote {path}")
    return path


def parse_args(ap: argparse.ArgumentParser, argv, threads: int) -> argparse.Namespace:
    """``ap.parse_args(argv)`` with ``--threads`` added and applied (``torch.set_num_threads``).

    The default is the thread count the committed results file was made with: results change
    at the rounding level with it, and Algorithm 2's arm rows follow such changes chaotically
    (README, `fig5_sensitivity.md`), so the command a results file names reproduces it only
    with the same count — whatever the machine's core count.
    """
    ap.add_argument(
        "--threads",
        type=int,
        default=threads,
        help=f"torch threads (default {threads}: as the committed results)",
    )
    args = ap.parse_args(argv)
    if args.threads < 1:
        ap.error(f"--threads must be at least 1, got {args.threads}")
    torch.set_num_threads(args.threads)
    return args


def state_dependent_data():
    """Train and test sets of Table I's state-dependent check (``table1.py``): a(x) at the angle
    pi/3 + 0.6 x1 + 0.4 x2, the linear null-space policy, 20 trials of 500 points."""
    from torch_constraints.systems import toy

    kw = dict(trials=20, constraint="state_dependent")
    return toy.generate("linear", 500, seed=21, **kw), toy.generate("linear", 500, seed=22, **kw)


def warm_up() -> None:
    """One tiny fit, so that one-off library initialisation is not timed."""
    g_ = torch.Generator().manual_seed(0)
    X = torch.rand(40, 2, generator=g_, dtype=torch.float64)
    tc.learn_constraints(
        X, torch.randn(40, 2, generator=g_, dtype=torch.float64), ns_basis=4, constraint_basis=4
    )
