"""Table II of the paper (§IV-B): the planar three-link arm, three task spaces, both methods.

Per task space and trial: 50 training and 50 test trajectories of 50 steps
(``PlanarArm.generate``); "learn a" is Algorithm 2 (step 1 with M = 100 k-means RBFs, rows with
M = 50), "learn λ" is Algorithm 1 with the Jacobian rows (x, z, ψ) as candidates (M = 16), on
the same step-1 estimate u~_ns (so NNCE is shared, as in the paper). Validation splits hold
out whole trajectories (``groups``). The trials of a task space are learnt in batched calls.
Writes ``experiments/results/table2.md``.

    python experiments/table2.py [--trials 50] [--batch 10] [--cache DIR] [--selections xz ...]

A run takes ~2 h on one thread. With ``--cache DIR`` every finished batch is stored under a key
of the library's source, the torch version, the threads and these options, and reused by a
later run with the same key: so a run can be split over processes (``--selections``) or
resumed, and the table is written once all batches are there (``--selections`` alone writes
nothing).
"""

from __future__ import annotations

import argparse
import hashlib
from pathlib import Path

import torch
from _common import (
    ARM_GROUPS,
    TABLE2_LABEL,
    TABLE2_PAPER_NPPE_MEAN,
    Timer,
    fmt,
    machine,
    parse_args,
    table2_data,
    warm_up,
    write,
)

import torch_constraints as tc
from torch_constraints.systems.planar_arm import PAPER_SELECTIONS, PlanarArm

PAPER = {  # Table II, x 1e-2, mean ± s.d.: NNCE, (NPPE, NPOE) learn a, (NPPE, NPOE) learn λ
    "xz": ("0.32 ± 1.07", ("3.54 ± 2.29", "0.06 ± 0.04"), ("0.30 ± 0.44", "0.04 ± 0.04")),
    "xpsi": ("3.89 ± 1.10", ("7.79 ± 12.0", "2.14 ± 6.48"), ("0.32 ± 1.42", "2.53 ± 1.11")),
    "zpsi": ("0.61 ± 0.60", ("2.80 ± 2.59", "0.43 ± 0.24"), ("0.24 ± 0.51", "0.14 ± 0.25")),
}


def cache_key(args) -> str:
    """What a cached batch depends on: the library's source and URDFs, torch, the threads and
    the options and code of this script (with the shared ``_common.py``; a change of any makes
    every cached batch stale)."""
    root = Path(tc.__file__).resolve().parent
    here = Path(__file__).resolve()
    h = hashlib.sha256()
    own = [here, here.with_name("_common.py")]
    for f in sorted([*root.rglob("*.py"), *(root.parent / "urdf").glob("*.urdf"), *own]):
        h.update(f.read_bytes())
    h.update(f"{torch.__version__} {torch.get_num_threads()} {args.batch} {args.dt}".encode())
    return h.hexdigest()[:16]


def run(arm: PlanarArm, selection: str, trials: range, batch: int, cache: Path | None = None):
    """Both methods on ``trials`` of one task space; returns per-trial errors, ranks, seconds.
    With ``cache`` (a folder) finished batches are loaded from and saved to it."""
    groups = ARM_GROUPS

    def phi(X):  # candidate rows: the task Jacobian, rows (x, z, psi)
        return arm.task(X)[1]

    out = {"a": [], "λ": []}
    seconds = {"step1": 0.0, "a": 0.0, "λ": 0.0}
    for start in range(trials.start, trials.stop, batch):
        ids = range(start, min(start + batch, trials.stop))
        path = None if cache is None else cache / f"{selection}_{ids.start}-{ids.stop - 1}.pt"
        if path is not None and path.is_file():
            got = torch.load(path)
            for key in out:
                out[key].append(got["errors"][key])
            for key in seconds:
                seconds[key] += got["seconds"][key]
            print(f"  {selection} trials {ids.start}-{ids.stop - 1}: from {path}", flush=True)
            continue
        train, test = table2_data(arm, selection, ids)
        with Timer() as t1:
            ns = tc.learn_constraints(
                train.X, train.U, ns_basis=100, centres="kmeans", max_rank=0, groups=groups
            )
            U_ns = ns.null_space_component(train.X)
        common = dict(null_space_component=U_ns, centres="kmeans", groups=groups)
        with Timer() as ta:
            model_a = tc.learn_constraints(train.X, train.U, constraint_basis=50, **common)
        with Timer() as tl:
            model_l = tc.learn_constraints(train.X, train.U, features=phi, constraint_basis=16, **common)
        seconds["step1"] += t1.seconds
        seconds["a"] += ta.seconds
        seconds["λ"] += tl.seconds
        nnce = tc.nnce(test.u_ns, ns.null_space_component(test.X), test.U)
        done = {}
        for key, model in (("a", model_a), ("λ", model_l)):
            e = evaluate_projection(model, test)
            e["NNCE"] = nnce
            e["rank"] = model.ranks
            out[key].append(e)
            done[key] = e
        if path is not None:
            secs = {"step1": t1.seconds, "a": ta.seconds, "λ": tl.seconds}
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(".tmp")
            torch.save({"errors": done, "seconds": secs}, tmp)
            tmp.replace(path)  # atomic: a killed run leaves no half-written batch
        print(
            f"  {selection} trials {ids.start}-{ids.stop - 1}: step 1 {t1.seconds:.1f} s, "
            f"learn a {ta.seconds:.1f} s, learn λ {tl.seconds:.1f} s",
            flush=True,
        )
    merged = {k: {m: torch.cat([e[m] for e in v]) for m in v[0]} for k, v in out.items()}
    return merged, seconds


def evaluate_projection(model, test) -> dict[str, torch.Tensor]:
    """NPPE and NPOE (eq. 15, 16) of a model given a precomputed u_ns (it has no u_ns model)."""
    N_learnt = model.projection(test.X)
    return {
        "NPPE": tc.nppe(test.N, N_learnt, test.pi, test.U),
        "NPOE": tc.npoe(N_learnt, test.u_ns, test.u_ts, test.U),
    }


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=50)
    ap.add_argument("--batch", type=int, default=10, help="trials per batched call")
    ap.add_argument("--dt", type=float, default=None, help="Euler step (default: PlanarArm's)")
    ap.add_argument("--out", default="table2.md")
    ap.add_argument("--cache", type=Path, default=None, help="folder of finished batches (resume, split)")
    ap.add_argument("--selections", nargs="+", choices=PAPER_SELECTIONS, default=None, help="only these")
    args = parse_args(ap, argv, threads=1)
    warm_up()
    arm = PlanarArm() if args.dt is None else PlanarArm(dt=args.dt)
    if args.selections is not None and args.cache is None:
        ap.error("--selections needs --cache (the batches are kept there for the full run)")
    cache = None if args.cache is None else args.cache / cache_key(args)
    if args.selections is not None:
        for sel in args.selections:
            run(arm, sel, range(args.trials), args.batch, cache)
        print("--selections: batches done; run without it to write the table")
        return
    rows, checks, total = [], [], 0.0
    per_trial = {}
    for sel in PAPER_SELECTIONS:
        res, sec = run(arm, sel, range(args.trials), args.batch, cache)
        total += sum(sec.values())
        per_trial[sel] = {k: v / args.trials for k, v in sec.items()}
        paper = PAPER[sel]
        for j, key in enumerate(("a", "λ")):
            e = res[key]
            ok = (e["rank"] == 2).double().mean().item()
            nnce = fmt(e["NNCE"]) if j == 0 else "″"
            rows.append(
                f"| {TABLE2_LABEL[sel]} | {nnce} | {paper[0] if j == 0 else ''} | learn {key} "
                f"| {fmt(e['NPPE'])} | {paper[1 + j][0]} | {fmt(e['NPOE'])} | {paper[1 + j][1]} | {ok:.0%} |"
            )
            med = 100 * e["NPPE"].median().item()
            bound = TABLE2_PAPER_NPPE_MEAN[sel][j] * (2 if key == "a" else 1)
            checks.append((sel, key, med, bound, ok))
        a_med, l_med = (100 * res[k]["NPPE"].median().item() for k in ("a", "λ"))
        checks.append((sel, "λ ≤ a", l_med, a_med, 1.0))
        print(f"{sel}: NPPE median learn a {a_med:.3g}, learn λ {l_med:.3g} (x1e-2)", flush=True)
    lines = []
    for sel, key, med, bound, ok in checks:
        if key == "λ ≤ a":
            lines.append(
                f"* {TABLE2_LABEL[sel]}: learn λ median {med:.3g} ≤ learn a median {bound:.3g}: "
                f"{'✓' if med <= bound else '✗'}"
            )
        else:
            rule = "2× the paper's mean" if key == "a" else "the paper's mean"
            lines.append(
                f"* {TABLE2_LABEL[sel]}, learn {key}: NPPE median {med:.3g} ≤ {bound:.3g} ({rule}): "
                f"{'✓' if med <= bound else '✗'}; correct rank {ok:.0%} {'✓' if ok >= 0.95 else '✗'}"
            )
    timing = "\n".join(
        f"| {TABLE2_LABEL[s]} | {t['step1']:.2f} | {t['a']:.2f} | {t['λ']:.2f} "
        f"| {t['step1'] + t['a']:.2f} | {t['step1'] + t['λ']:.2f} |"
        for s, t in per_trial.items()
    )
    text = f"""# Table II — planar three-link arm (§IV-B)

Test-set errors ×10⁻², **mean ± s.d. (median)** over {args.trials} trials per task space; "paper"
columns are the paper's Table II (mean ± s.d.). Each trial: 50 training and 50 test
trajectories × 50 steps (`PlanarArm.generate`, gain 1, Δt = {arm.dt}, seeds 2i and 2i+1).
Step 1: `ns_basis=100` k-means RBFs by eq. (6), shared by both methods (NNCE is one column, as
in the paper). "learn a" (Algorithm 2): `constraint_basis=50`; "learn λ" (Algorithm 1):
`features=phi`, the rows (x, z, ψ) of the task Jacobian, `constraint_basis=16`. Library
defaults otherwise (`row_model="auto"`, rows by eq. 8/12, rank by eq. 10), validation splits
by trajectory (`groups`). Trials batched {args.batch} per call. Made by
`python experiments/table2.py{"" if args.dt is None else f" --dt {args.dt}"}` ({machine()}).

| constraint | NNCE | paper | method | NPPE | paper | NPOE | paper | correct rank |
|---|---|---|---|---|---|---|---|---|
{chr(10).join(rows)}

## Acceptance checks

{chr(10).join(lines)}

## Seconds per trial (CPU, batched calls divided by the number of trials)

| constraint | step 1 | learn a rows | learn λ rows | learn a total | learn λ total |
|---|---|---|---|---|---|
{timing}

All {3 * args.trials} trials of both methods took **{total:.0f} s**.
"""
    write(args.out, text)


if __name__ == "__main__":
    torch.set_default_dtype(torch.float64)
    main()
