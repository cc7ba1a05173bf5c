"""Exported models in a control loop: microseconds per state on one CPU core, written to
``experiments/results/export.md``.

Models: the linear toy (Algorithm 2, 16 RBFs, rank 1, with a learnt RBF policy), the planar
arm with task space (x, z) by Algorithm 1 (candidate rows: the URDF Jacobian, rank 2) and by
Algorithm 2. For each: the model's own predictions (``projection``, ``constraint``,
``null_space_component``: three calls), the ``torch.export`` program
(``torch.export.load(path).module()``) and the AOTInductor package
(``torch._inductor.aoti_load_package``), each at one state and per state of a batch of 1 000;
the largest difference of each output from the model's (relative to the output's largest
entry, at least 1); the seconds to export.

    python experiments/export_bench.py [--repeats 2000]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import torch
from _common import machine, parse_args, write

import torch_constraints as tc
from torch_constraints.systems import planar_arm, toy


def models():
    d = toy.generate("linear", 150, seed=1)[0]
    yield "toy, linear (Alg. 2, policy)", tc.learn_constraints(d.X, d.U, policy="rbf"), d.X
    arm = planar_arm.PlanarArm()
    a = arm.generate("xz", n_traj=20, n_steps=40, seed=0)
    f = tc.JacobianRows(planar_arm.DEFAULT_URDF, "end_effector")
    yield "planar arm, task xz (Alg. 1)", tc.learn_constraints(a.X, a.U, features=f, groups=a.traj), a.X
    yield "planar arm, task xz (Alg. 2)", tc.learn_constraints(a.X, a.U, groups=a.traj), a.X


def per_call(fn, x, repeats: int) -> float:
    """Median over 5 rounds of the mean seconds of one call."""
    for _ in range(max(10, repeats // 20)):
        fn(x)
    rounds = []
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(repeats):
            fn(x)
        rounds.append((time.perf_counter() - t0) / repeats)
    return sorted(rounds)[2]


def rel_diff(out, ref) -> float:
    worst = 0.0
    for o, r in zip(out, ref, strict=True):
        if r.numel():
            worst = max(worst, float((o - r).abs().max()) / max(1.0, float(r.abs().max())))
    return worst


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=2000, help="calls per timing round (one state)")
    args = parse_args(ap, argv, threads=1)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, model, X in models():

            def eager(x, model=model):
                out = [model.projection(x), model.constraint(x)]
                if model.null_space_model is not None:
                    out.append(model.null_space_component(x))
                if model.policy_model is not None:
                    out.append(model.policy(x))
                return out

            t0 = time.perf_counter()
            prog = torch.export.load(model.export(Path(tmp) / "m.pt2")).module()
            t_prog = time.perf_counter() - t0
            t0 = time.perf_counter()
            aoti = torch._inductor.aoti_load_package(str(model.export(Path(tmp) / "c.pt2", compiled=True)))
            t_aoti = time.perf_counter() - t0
            x1, xb = X[:1], X[torch.arange(1000) % len(X)]
            ref1, refb = eager(x1), eager(xb)
            for label, fn, t_exp in (
                ("model", eager, 0.0),
                ("torch.export", prog, t_prog),
                ("AOTInductor", aoti, t_aoti),
                # the runner without the wrapper's per-call parsing of its input/output specs
                ("AOTInductor, .loader.run", lambda x, run=aoti.loader.run: run([x]), t_aoti),
            ):
                one = per_call(fn, x1, args.repeats)
                batch = per_call(fn, xb, max(5, args.repeats // 200)) / len(xb)
                diff = max(rel_diff(fn(x1), ref1), rel_diff(fn(xb), refb))
                ns = model.null_space_model
                w = float(ns.weight.detach().abs().max()) if ns is not None else 0.0
                rows.append((name, model.rank, label, one * 1e6, batch * 1e6, diff, t_exp, float(w)))
                print(
                    f"{name:32s} {label:25s} {one * 1e6:9.1f} us  "
                    f"batch {batch * 1e6:7.2f} us/state  diff {diff:.1e}"
                )
    lines = [
        "# Exported models: microseconds per state",
        "",
        "`model.export(path)` (a `torch.export` program, run by `torch.export.load(path).module()`) and "
        "`model.export(path, compiled=True)` (an AOTInductor package, run by "
        "`torch._inductor.aoti_load_package(path)`; C++: `AOTIModelPackageLoader`) against the "
        "model's own `projection`, `constraint`, `null_space_component` (and `policy`) calls. "
        'Outputs: N~, A~, u~_ns (, pi~). "diff": the largest difference from the model\'s outputs, '
        "relative to each output's largest entry (at least 1), at one state and over the batch. "
        f"Made by `python experiments/export_bench.py` ({machine()}).",
        "",
        "| model | rank | largest step-1 weight | runs as | µs, one state | µs per state, batch of 1000 "
        "| diff | export s |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, rank, label, one, batch, diff, t_exp, w in rows:
        t = f"{t_exp:.1f}" if t_exp else "–"
        lines.append(f"| {name} | {rank} | {w:.3g} | {label} | {one:.1f} | {batch:.2f} | {diff:.1e} | {t} |")
    lines += [
        "",
        "`.loader.run([x])` is the package's runner called directly: the Python wrapper "
        "(`aoti_load_package(path)(x)`) parses its input and output specs at every call, about "
        "20 µs; from C++ the runner is called as `AOTIModelPackageLoader::run`.",
        "",
        "Reading: the compiled package runs one state in tens of microseconds (a 1 kHz control loop "
        "has 1 000), the model's own calls and the op-by-op `torch.export` program take "
        "milliseconds (Python dispatch of each operation). The `torch.export` program is the model's "
        "arithmetic (the same kernels; beyond 25 states the RBF distances take one formula where the "
        "model switches to a matrix product). The compiled code reorders floating-point sums: where "
        "u~_ns is a sum of large cancelling terms (the step-1 weights in the third column), its "
        "rounding differences grow with them.",
    ]
    write("export.md", "\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
