"""Speed benchmarks, printed and written to ``experiments/results/bench.md``.

(a) the median single Table I trial (steps 1–3, 150 points, one problem per call; with the
default threads and with one) and the whole of Table I (150 trials, batched per policy);
(b) Levenberg–Marquardt against torch.optim.LBFGS on the same single trials; (c) one Table II
trial of the planar arm (2 500 points) for both methods;
(d) batched FK + Jacobians of the arm's URDF chain (pytorch-kinematics) at N = 1e4 and 1e5;
(e) one planar-arm problem (Q = 3, rank 2, steps 1–3, library defaults) at N = 1e3 … 1e6, each
in a fresh process for its wall time and peak RSS; (f) B = 1, 10, 150 toy problems of 150 points
in one batched call. ``--device cuda`` runs (a), (e) and (f) on the GPU (the device is named).
``--baseline DIR`` (another checkout, e.g. ``git worktree add /tmp/base HEAD~3``) times Table I
in one call with that code and with this code, alternating fresh processes: on shared machines
that drift 2x within an hour, only such interleaved runs compare two versions. ``--profile``
instead writes ``bench_profile.md``: where the time of the targets' slow cases goes (cProfile:
solver calls, Gauss-Newton linearisations, held-out regressions, QR factorisations, and the
library functions with the most own time).

    python experiments/bench.py [--device cuda] [--sizes 1e3 1e4 1e5 1e6] [--skip-table2]
                                [--baseline DIR [--rounds 3]] [--profile]
"""

from __future__ import annotations

import argparse
import cProfile
import json
import os
import pstats
import resource
import statistics
import subprocess
import sys
from pathlib import Path

import torch
from _common import Timer, machine, machine_probe, parse_args, warm_up, write

import torch_constraints as tc
from torch_constraints.systems import toy
from torch_constraints.systems.planar_arm import PlanarArm


def table2_trial(selection: str = "xz") -> dict[str, float]:
    """Seconds of one Table II trial (settings of experiments/table2.py), per stage."""
    arm = PlanarArm()
    d = arm.generate(selection, 50, 50, seed=0)
    with Timer() as t1:
        ns = tc.learn_constraints(d.X, d.U, ns_basis=100, centres="kmeans", max_rank=0, groups=d.traj)
        U_ns = ns.null_space_component(d.X)
    common = dict(null_space_component=U_ns, centres="kmeans", groups=d.traj)
    with Timer() as ta:
        tc.learn_constraints(d.X, d.U, constraint_basis=50, **common)
    with Timer() as tl:
        tc.learn_constraints(d.X, d.U, features=lambda X: arm.task(X)[1], constraint_basis=16, **common)
    return {"step1": t1.seconds, "a": ta.seconds, "λ": tl.seconds}


def jacobian_times(sizes=(10_000, 100_000), repeats: int = 3) -> dict[int, float]:
    """Median seconds of ``planar_task`` (FK + 6xD Jacobian via pytorch-kinematics, float64)."""
    arm = PlanarArm()
    g = torch.Generator().manual_seed(0)
    out = {}
    for n in sizes:
        q = torch.rand(n, 3, generator=g, dtype=torch.float64) * 3 - 1.5
        arm.task(q[:10])
        times = []
        for _ in range(repeats):
            with Timer() as t:
                arm.chain.jacobian(q)
            times.append(t.seconds)
        out[n] = statistics.median(times)
    return out


def single_trials(policy: str, n: int, solver: str = "lm", device=None, method: str = "joint") -> list[float]:
    data = toy.generate(policy, 150, trials=n, seed=7)
    times = []
    for i in range(n):
        with Timer() as t:
            tc.learn_constraints(data.X[i], data.U[i], solver=solver, device=device, method=method)
            _sync(device)
        times.append(t.seconds)
    return times


def _sync(device) -> None:
    if device is not None and torch.device(device).type == "cuda":
        torch.cuda.synchronize()


def _rss_gb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20  # KiB on Linux


def scale_child(n: int, device=None) -> dict:
    """One planar-arm problem ((x, z), 50-step trajectories, library defaults with k-means
    centres and trajectory groups) of ``n`` points; run in its own process by :func:`scaling`."""
    arm = PlanarArm()
    warm_up()
    with Timer() as tg:
        d = arm.generate("xz", max(2, n // 50), 50, seed=0)
    rss0 = _rss_gb()
    with Timer() as t:
        m = tc.learn_constraints(d.X, d.U, centres="kmeans", groups=d.traj, device=device)
        _sync(device)
    nppe = float(tc.nppe(d.N, m.projection(d.X).cpu(), d.pi, d.U))
    return {
        "n": len(d.X),
        "gen_s": tg.seconds,
        "learn_s": t.seconds,
        "rank": m.rank,
        "nppe": nppe,
        "rss_data_gb": rss0,
        "rss_peak_gb": _rss_gb(),
    }


def scaling(sizes, device=None) -> list[dict]:
    out = []
    for n in sizes:
        cmd = [sys.executable, str(Path(__file__).resolve()), "--scale-child", str(int(n))]
        cmd += ["--threads", str(torch.get_num_threads())]
        if device is not None:
            cmd += ["--device", device]
        res = subprocess.run(cmd, capture_output=True, text=True, check=True)
        r = json.loads(res.stdout.strip().splitlines()[-1])
        print(
            f"arm N={r['n']}: learn {r['learn_s']:.2f} s, peak RSS {r['rss_peak_gb']:.2f} GB, "
            f"rank {r['rank']}",
            flush=True,
        )
        out.append(r)
    return out


def seven_dof_child(n: int) -> dict:
    """Issue 22's 7-DoF scale: ``P = Q = 7``, a constant rank-3 constraint, ``n`` points,
    ``ns_basis=200``, library defaults otherwise; run in its own process by :func:`seven_dof`."""
    from torch_constraints.systems import synthetic

    warm_up()
    d = synthetic.constant_constraint(7, 3, n, seed=0)
    rss0 = _rss_gb()
    with Timer() as t:
        m = tc.learn_constraints(d.X, d.U, ns_basis=200)
    e = float(tc.nppe(d.N, m.projection(d.X), d.pi, d.U))
    return {
        "n": n,
        "learn_s": t.seconds,
        "rank": m.rank,
        "nppe": e,
        "rss_data_gb": rss0,
        "rss_peak_gb": _rss_gb(),
    }


def seven_dof(sizes=(2_000, 20_000)) -> list[dict]:
    out = []
    for n in sizes:
        cmd = [sys.executable, str(Path(__file__).resolve()), "--seven-dof-child", str(int(n))]
        cmd += ["--threads", str(torch.get_num_threads())]
        res = subprocess.run(cmd, capture_output=True, text=True, check=True)
        r = json.loads(res.stdout.strip().splitlines()[-1])
        print(
            f"7-DoF N={n}: {r['learn_s']:.2f} s, peak RSS {r['rss_peak_gb']:.2f} GB, rank {r['rank']}",
            flush=True,
        )
        out.append(r)
    return out


def one_thread_problem(n: int, repeats: int = 10) -> float:
    """Median seconds of one limit-cycle problem of ``n`` points with one torch thread."""
    d = toy.generate("limit_cycle", n, trials=repeats, seed=5)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        times = []
        for i in range(repeats):
            with Timer() as t:
                tc.learn_constraints(d.X[i], d.U[i])
            times.append(t.seconds)
    finally:
        torch.set_num_threads(threads)
    return statistics.median(times)


def ar10_trial() -> tuple[float, int]:
    """Seconds and rank of one AR10 trial (``experiments/ar10.py``'s data and defaults)."""
    from _common import AR10_DEFAULT, AR10_N_STEPS, AR10_N_TRAJ

    from torch_constraints.systems.ar10 import AR10Hand

    d = AR10Hand().generate_many([0], AR10_N_TRAJ, AR10_N_STEPS)[0]
    with Timer() as t:
        m = tc.learn_constraints(d.X, d.U, groups=d.traj, **AR10_DEFAULT)
    return t.seconds, m.rank


def targets(skip_table2: bool) -> list[str]:
    """Issue 22's speed targets, measured; Markdown lines."""
    rows = ["| measurement | value | target |", "|---|---|---|"]
    rows.append(f"| Table I, 150 trials in one call (best of 2) | {table1_one_call():.2f} s | ≤ 1.0 s |")
    for n, target in ((150, "≤ 20 ms"), (2000, "≤ 50 ms")):
        sec = one_thread_problem(n)
        print(f"one limit-cycle problem N={n}, 1 thread: {sec * 1e3:.1f} ms", flush=True)
        rows.append(
            f"| one limit-cycle problem, N = {n}, one thread (median of 10) | {sec * 1e3:.1f} ms | {target} |"
        )
    sec, rank = ar10_trial()
    print(f"AR10 trial: {sec:.1f} s, rank {rank}", flush=True)
    rows.append(f"| AR10 trial, defaults (`ar10.py`'s data; rank {rank}) | {sec:.1f} s | ≤ 10 s |")
    if not skip_table2:
        t2 = table2_trial()
        print(f"Table II trial (x, z): {t2}", flush=True)
        rows.append(
            f"| Table II trial (x, z): step 1 shared + learn a + learn λ | "
            f"{t2['step1'] + t2['a'] + t2['λ']:.1f} s (step 1 {t2['step1']:.1f}, a {t2['a']:.1f}, "
            f"λ {t2['λ']:.1f}) | ≤ 4 s |"
        )
    sev = seven_dof()
    for r in sev:
        rows.append(
            f"| 7-DoF scale, N = {r['n']}, 200 RBFs, rank-3 constant (rank {r['rank']}, "
            f"NPPE {r['nppe']:.2g}) "
            f"| {r['learn_s']:.1f} s, peak RSS {r['rss_peak_gb']:.2f} GB | ≤ 60 s, ≤ 4 GB at 2·10⁴ |"
        )
    if len(sev) == 2:
        rows.append(
            f"| 7-DoF cost ratio N = 2·10⁴ / 2·10³ | {sev[1]['learn_s'] / sev[0]['learn_s']:.1f} "
            "| ≤ 10 (linear) |"
        )
    return rows


#: what --profile counts: label -> (end of the file name, function name), matched in cProfile's keys
COUNTED = {
    "LM solves": ("lm.py", "levenberg_marquardt"),
    "Gauss–Newton linearisations": ("problem.py", "linearize"),
    "held-out regressions": ("predict.py", "loo_residuals"),
    "QR factorisations": ("~", "linalg_qr"),
}


def profiled(fn) -> tuple[float, pstats.Stats]:
    """Seconds of ``fn()`` under cProfile (its overhead included) and the statistics."""
    pr = cProfile.Profile()
    with Timer() as t:
        pr.enable()
        fn()
        pr.disable()
    return t.seconds, pstats.Stats(pr)


def profile_row(label: str, seconds: float, st: pstats.Stats, top: int = 4) -> str:
    """A Markdown row: seconds, the COUNTED calls (and their cumulative seconds), and the
    library functions with the most own time."""
    calls = []
    for file, fn in COUNTED.values():
        hits = [v for k, v in st.stats.items() if k[0].endswith(file) and fn in k[2]]
        n, cum = sum(v[1] for v in hits), sum(v[3] for v in hits)
        calls.append(f"{n} ({cum:.2f} s)")
    mine = sorted(((v[2], k) for k, v in st.stats.items()), reverse=True)[:top]
    own = ", ".join(f"`{_function_name(k)}` {t:.2f}" for t, k in mine)
    return f"| {label} | {seconds:.2f} | " + " | ".join(calls) + f" | {own} |"


def _function_name(key: tuple) -> str:
    """``learn/step1.py:fit`` for a Python function, ``linalg_qr`` / ``matmul`` for a built-in."""
    file, _, name = key
    if file == "~":  # "<built-in method torch._C._linalg.linalg_qr>", "<method 'bmm' of ...>"
        name = name.strip("<>").split("'")[1] if "'" in name else name.strip("<>").split(".")[-1]
        return name
    return f"{Path(file).parent.name}/{Path(file).name}:{name}"


def profile() -> list[str]:
    """``--profile``: the slow cases of issue 22's targets, stage by stage."""
    head = "| case | s (profiled) | " + " | ".join(COUNTED) + " | most own time (s) |"
    rows = [head, "|" + "---|" * (len(COUNTED) + 3)]
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        for n in (150, 2000):
            d = toy.generate("limit_cycle", n, trials=1, seed=5)
            sec, st = profiled(lambda d=d: tc.learn_constraints(d.X[0], d.U[0]))
            rows.append(profile_row(f"one limit-cycle problem, N = {n}, one thread", sec, st))
            print(rows[-1], flush=True)
    finally:
        torch.set_num_threads(threads)
    arm = PlanarArm()
    d = arm.generate("xz", 50, 50, seed=0)
    out = {}

    def step1():
        ns = tc.learn_constraints(d.X, d.U, ns_basis=100, centres="kmeans", max_rank=0, groups=d.traj)
        out["U_ns"] = ns.null_space_component(d.X)

    sec, st = profiled(step1)
    rows.append(profile_row("Table II trial (x, z): step 1 (M = 100)", sec, st))
    print(rows[-1], flush=True)
    common = dict(null_space_component=out["U_ns"], centres="kmeans", groups=d.traj)
    stages = (
        ("learn a rows (Alg. 2, M = 50)", dict(constraint_basis=50)),
        ("learn λ rows (Alg. 1, M = 16)", dict(features=lambda X: arm.task(X)[1], constraint_basis=16)),
    )
    for label, kw in stages:
        sec, st = profiled(lambda kw=kw: tc.learn_constraints(d.X, d.U, **kw, **common))
        rows.append(profile_row(f"Table II trial (x, z): {label}", sec, st))
        print(rows[-1], flush=True)
    return rows


def table1_batch() -> tuple[torch.Tensor, torch.Tensor]:
    """Table I's 150 training sets (the three policies' 50 trials) as one batch ``X, U``."""
    ds = [toy.generate(p, 150, trials=50, seed=toy.POLICIES.index(p)) for p in toy.POLICIES]
    return torch.cat([d.X for d in ds]), torch.cat([d.U for d in ds])


def table1_one_call(device=None) -> float:
    """Best of two runs of Table I's 150 trials as one batched call (after a warm-up)."""
    X, U = table1_batch()
    times = []
    for _ in range(2):
        with Timer() as t:
            tc.learn_constraints(X, U, device=device)
            _sync(device)
        times.append(t.seconds)
    return min(times)


def against_baseline(baseline: str, rounds: int) -> list[str]:
    """Table I in one call, this code against the checkout ``baseline``, in alternating fresh
    processes (``rounds`` each); returns Markdown lines."""
    base = Path(baseline).resolve()
    if not (base / "torch_constraints" / "__init__.py").is_file():
        raise SystemExit(f"--baseline: no torch_constraints package in {base}")
    here = Path(__file__).resolve().parents[1]

    def rev(d: Path) -> str:
        def git(*a):
            return subprocess.run(["git", "-C", str(d), *a], capture_output=True, text=True).stdout.strip()

        # uncommitted changes to the library (results files do not count)
        changes = " + changes" if git("status", "--porcelain", "--", "torch_constraints") else ""
        return (git("rev-parse", "--short", "HEAD") or "?") + changes

    times: dict[str, list[float]] = {"baseline": [], "this": []}
    for _ in range(rounds):
        for name, root in (("baseline", base), ("this", here)):
            cmd = [sys.executable, str(Path(__file__).resolve()), "--table1-child"]
            cmd += ["--threads", str(torch.get_num_threads())]
            env = {**os.environ, "PYTHONPATH": str(root)}
            res = subprocess.run(cmd, capture_output=True, text=True, check=True, env=env)
            r = json.loads(res.stdout.strip().splitlines()[-1])
            if Path(r["package"]).resolve() != root / "torch_constraints":
                raise SystemExit(f"--baseline: the child imported {r['package']}, not {root}")
            times[name].append(r["seconds"])
            print(f"Table I one call, {name}: {r['seconds']:.2f} s", flush=True)
    rows = ["| code | runs (s, alternating) | best |", "|---|---|---|"]
    for name, root in (("baseline", base), ("this", here)):
        runs = ", ".join(f"{x:.2f}" for x in times[name])
        rows.append(f"| {name} `{rev(root)}` | {runs} | **{min(times[name]):.2f}** |")
    ratio = min(times["this"]) / min(times["baseline"])
    rows.append(f"\nBest this / best baseline = {ratio:.2f}.")
    return rows


def batch_sizes(sizes=(1, 10, 150), device=None) -> dict[int, float]:
    """Seconds of one batched call on ``B`` limit-cycle problems of 150 points."""
    out = {}
    for B in sizes:
        d = toy.generate("limit_cycle", 150, trials=B, seed=11)
        with Timer() as t:
            tc.learn_constraints(d.X, d.U, device=device)
            _sync(device)
        out[B] = t.seconds
        print(f"B={B}: {t.seconds:.2f} s", flush=True)
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default=None, help="e.g. cuda (default: the CPU)")
    ap.add_argument("--sizes", type=float, nargs="*", default=[1e3, 1e4, 1e5, 1e6])
    ap.add_argument("--skip-table2", action="store_true")
    ap.add_argument(
        "--out", default=None, help="results file (default bench.md; bench_targets.md with --targets-only)"
    )
    ap.add_argument("--baseline", default=None, help="another checkout to time Table I against")
    ap.add_argument("--rounds", type=int, default=3, help="alternating runs per code with --baseline")
    ap.add_argument("--scale-child", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--table1-child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--seven-dof-child", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--targets-only", action="store_true", help="only issue 22's targets")
    ap.add_argument("--profile", action="store_true", help="where the time goes: bench_profile.md")
    args = parse_args(ap, argv, threads=2)
    if args.profile:
        warm_up()
        rows = profile()
        write(
            args.out or "bench_profile.md",
            "# Where the time goes (issue 22)\n\n"
            f"cProfile of the slow cases of `bench.md`'s speed targets, on {machine()} (the limit "
            "cycle with one thread). Made by `python experiments/bench.py --profile`. Seconds "
            "include the profiler's overhead (compare `bench.md`'s unprofiled seconds). Each "
            "count column: calls (their cumulative seconds); the last, the functions (torch "
            "operations included) with the most own time. cProfile sees function calls only: a "
            "tensor operator (`@`, `*`) counts in its caller's own time.\n\n" + "\n".join(rows) + "\n",
        )
        return
    if args.seven_dof_child is not None:
        print(json.dumps(seven_dof_child(args.seven_dof_child)))
        return
    if args.targets_only:
        warm_up()
        rows = targets(args.skip_table2)
        write(
            args.out or "bench_targets.md",
            f"# Speed targets (issue 22)\n\nOn {machine()}. Made by "
            "`python experiments/bench.py --targets-only`.\n\n" + "\n".join(rows) + "\n",
        )
        return
    if args.scale_child is not None:
        print(json.dumps(scale_child(args.scale_child, args.device)))
        return
    if args.table1_child:
        warm_up()
        print(json.dumps({"seconds": table1_one_call(args.device), "package": str(Path(tc.__file__).parent)}))
        return
    dev = args.device
    warm_up()
    probe0 = machine_probe()
    print(f"machine probe: {probe0[0]:.1f} GFLOP/s, {probe0[1]:.1f} us per small op")
    lines = []
    singles = {}
    for policy in toy.POLICIES:
        singles[policy] = single_trials(policy, 10, device=dev)
        print(f"single trial {policy}: median {statistics.median(singles[policy]):.3f} s")
    all_single = [t for ts in singles.values() for t in ts]
    # One problem of 150 points is thousands of tiny ops: a second intra-op thread only adds
    # synchronisation there (on these shared 2-core machines it was often 2-3x slower).
    single1 = []
    if dev is None and torch.get_num_threads() > 1:
        n_threads = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            single1 = [t for policy in toy.POLICIES for t in single_trials(policy, 10)]
        finally:
            torch.set_num_threads(n_threads)
        print(f"single trial, 1 thread: median {statistics.median(single1):.3f} s")
    table1 = {}
    for policy in toy.POLICIES:
        d = toy.generate(policy, 150, trials=50, seed=toy.POLICIES.index(policy))
        with Timer() as t:
            tc.learn_constraints(d.X, d.U, device=dev)
            _sync(dev)
        table1[policy] = t.seconds
        print(f"Table I {policy}, 50 trials batched: {t.seconds:.2f} s")
    total = sum(table1.values())
    X1, U1 = table1_batch()
    with Timer() as t_one:  # the three policies' 150 trials as one batch of independent problems
        tc.learn_constraints(X1, U1, device=dev)
        _sync(dev)
    print(f"Table I, 150 trials in one call: {t_one.seconds:.2f} s")
    with Timer() as t_refined:  # the same with the joint refit of constant constraints
        tc.learn_constraints(X1, U1, device=dev, method="paper", refine="eq10")
        _sync(dev)
    print(f"Table I, 150 trials in one call, refine='eq10': {t_refined.seconds:.2f} s")
    t_whole = None
    if dev is None and torch.get_num_threads() > 1:  # the same without splitting the batch
        with Timer() as t_whole:
            tc.learn_constraints(X1, U1, workers=1)
        print(f"Table I, one call, workers=1: {t_whole.seconds:.2f} s")
    # the solvers run in the paper's steps (the default's closed form is exact on the toy)
    lbfgs = single_trials("limit_cycle", 3, solver="lbfgs", method="paper")
    lm = single_trials("limit_cycle", 3, method="paper")
    lines.append("| measurement | value |")
    lines.append("|---|---|")
    for policy in toy.POLICIES:
        lines.append(
            f"| single Table I trial, {policy} (median of 10) | {statistics.median(singles[policy]):.3f} s |"
        )
    lines.append(
        f"| single Table I trial, all policies (median of 30) | {statistics.median(all_single):.3f} s |"
    )
    if single1:
        lines.append(
            "| **single Table I trial, all policies, `torch.set_num_threads(1)`** (median of 30) "
            f"| **{statistics.median(single1):.3f} s** |"
        )
    for policy in toy.POLICIES:
        lines.append(f"| Table I, {policy}: 50 trials in one batched call | {table1[policy]:.2f} s |")
    lines.append(f"| **Table I, all 150 trials** (three calls) | **{total:.2f} s** |")
    lines.append(f"| **Table I, all 150 trials in one batched call** | **{t_one.seconds:.2f} s** |")
    lines.append(
        '| **the same with `refine="eq10"`** (joint closed-form refit of constant constraints) '
        f"| **{t_refined.seconds:.2f} s** |"
    )
    if t_whole is not None:
        lines.append(
            f"| the same, `workers=1` (one solve on {torch.get_num_threads()} torch threads, "
            f"not split over threads) | {t_whole.seconds:.2f} s |"
        )
    lines.append(
        "| single limit-cycle trial, `method=\"paper\"`, solver='lbfgs' (median of 3) "
        f"| {statistics.median(lbfgs):.2f} s "
        f"(LM: {statistics.median(lm):.3f} s) |"
    )
    if not args.skip_table2:
        t2 = table2_trial()
        print(f"Table II trial (x, z): {t2}")
        lines.append(f"| Table II trial (x, z), step 1 (M = 100, 2 500 points) | {t2['step1']:.2f} s |")
        lines.append(f"| Table II trial, learn a rows (Alg. 2, M = 50) | {t2['a']:.2f} s |")
        lines.append(f"| Table II trial, learn λ rows (Alg. 1, M = 16) | {t2['λ']:.2f} s |")
        lines.append(
            f"| **Table II trial, learn a / learn λ (steps 1–3)** | **{t2['step1'] + t2['a']:.2f} s / "
            f"{t2['step1'] + t2['λ']:.2f} s** |"
        )
        for n, sec in jacobian_times().items():
            print(f"Jacobian N={n}: {sec:.3f} s")
            lines.append(f"| arm FK + Jacobian (6×3, pytorch-kinematics), N = {n:.0e} | {sec * 1e3:.1f} ms |")
    bsz = batch_sizes(device=dev)
    blines = ["| B | seconds (one call) | ms per problem |", "|---|---|---|"]
    blines += [f"| {B} | {sec:.2f} | {1e3 * sec / B:.1f} |" for B, sec in bsz.items()]
    sc = scaling(args.sizes, dev) if args.sizes else []
    slines = [
        "| N | learn (s) | peak RSS (GB) | RSS after data (GB) | rank | NPPE (train) |",
        "|---|---|---|---|---|---|",
    ]
    slines += [
        f"| {r['n']:.0e} | {r['learn_s']:.2f} | {r['rss_peak_gb']:.2f} | {r['rss_data_gb']:.2f} "
        f"| {r['rank']} | {r['nppe']:.3g} |"
        for r in sc
    ]
    by_n = {r["n"]: r["learn_s"] for r in sc}
    ratio = f"t(1e5)/t(1e4) = {by_n[100000] / by_n[10000]:.1f}" if {10000, 100000} <= set(by_n) else ""
    base_lines = against_baseline(args.baseline, args.rounds) if args.baseline else []
    base_text = ""
    if base_lines:
        base_text = f"""
## Against an earlier version (Table I, 150 trials in one call)

Each run in a fresh process, best of two calls after a warm-up; the two versions alternate, so
both see the same machine state.

{chr(10).join(base_lines)}
"""
    target_lines = targets(args.skip_table2) if dev is None else []
    target_text = ""
    if target_lines:
        target_text = f"""
## Speed targets (issue 22)

Library defaults; the 7-DoF runs each in a fresh process (peak RSS of that process, data
included).

{chr(10).join(target_lines)}
"""
    where = machine() if dev is None else f"{machine()}, device {dev} ({torch.cuda.get_device_name()})"
    text = f"""# Benchmarks

Library defaults (`method="joint"`: where the constant closed form is exact — every Table I
trial, AR10, the 7-DoF constant case — it is the whole fit; elsewhere, as for the planar arm,
the paper's steps 1–3: eq. 6, rows by eq. 8 with the last refined by eq. 10, rank by eq. 10),
float64, on {where}. Made by `python experiments/bench.py`; times exclude one
warm-up call per process. The C peer, for comparison (single-threaded): ~0.15–0.19 s per trial,
~45 s for the 150 trials, and it aborts in 29–56 % of trials. A single 150-point problem is
thousands of tiny tensor ops, where a second intra-op thread only adds synchronisation: it is
also timed with one thread (`torch.set_num_threads(1)`, what we recommend for one small
problem; batches of problems gain from the second core). Batches of at least 16 problems per
torch thread are split over the threads (`workers="auto"`: each part one batched solve with
one torch thread; Table I's 50- and 150-problem calls, B = 150 below).

{chr(10).join(lines)}

## Batched independent problems (limit cycle, 150 points each, one call)

{chr(10).join(blines)}

## One planar-arm problem against N

Task space (x, z), trajectories of 50 steps (`PlanarArm.generate`), `tc.learn_constraints(X, U,
centres="kmeans", groups=traj)` otherwise defaults (16 RBFs both steps; above `select_points`
= 2 500 points model selection runs on a subsample of whole trajectories and the final fits on
all points). Each N in a fresh process; peak RSS of that process (data included). {ratio}

{chr(10).join(slines)}
{target_text}{base_text}"""
    probe1 = machine_probe()
    text += (
        "\nMachine probe (`machine_probe`, library-independent: float64 GFLOP/s of step-1-sized "
        "batched products, µs per small torch op; these shared machines drift 2× within an hour): "
        f"{probe0[0]:.1f} GFLOP/s, {probe0[1]:.1f} µs before the runs; "
        f"{probe1[0]:.1f} GFLOP/s, {probe1[1]:.1f} µs after.\n"
    )
    write(args.out or "bench.md", text)


if __name__ == "__main__":
    torch.set_default_dtype(torch.float64)
    main()
