"""Bitwise snapshot of model outputs, for behaviour-neutral refactors.

Fits a fixed set of cases through the public API only (so the harness survives changes of
the internals) and records every output that a refactor must leave unchanged: predictions at
test states, eq. (10) per rank, ranks, what training chose (``train_info``) and the logged
solver histories. Compare a refactor with the code before it on the same machine (rounding
depends on the CPU's vector extension and the thread count)::

    git worktree add /tmp/base HEAD            # the code before the change
    PYTHONPATH=/tmp/base python tools/snapshot.py save /tmp/before.pt
    python tools/snapshot.py compare /tmp/before.pt   # exit status 1 on any difference

``--cases a,b`` runs some cases only; ``list`` names them. ``--method paper`` gives every
fit that names no method the paper's (to compare with snapshots taken when it was the
default; fits made inside the library, such as an ensemble's members, keep the default).
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from collections.abc import Callable

import torch

import torch_constraints as tc
from torch_constraints.systems import toy
from torch_constraints.systems.ar10 import AR10Hand
from torch_constraints.systems.planar_arm import PlanarArm

CASES: dict[str, Callable[[], dict]] = {}


def case(fn):
    CASES[fn.__name__] = fn
    return fn


def _info(model) -> dict:
    info = model.train_info
    out = {}
    if info is None:
        return out
    for name in ("eq10", "ns_cost", "row_kind", "choice", "row_ridge", "refined"):
        v = getattr(info, name, None)
        if v is not None:
            out[f"info.{name}"] = v
    out["info.sizes"] = torch.tensor([info.ns_basis, info.constraint_basis])
    for k, (tag, hist) in enumerate(info.log):
        out[f"log.{k}.{tag}"] = hist
    return out


def _outputs(model, X) -> dict:
    out = {"ranks": model.ranks, "eq10": model.eq10, "projection": model.projection(X)}
    out["constraint"] = model.constraint(X)
    try:
        out["u_ns"] = model.null_space_component(X)
    except RuntimeError:
        pass
    try:
        out["policy"] = model.policy(X)
    except RuntimeError:
        pass
    if model.algorithm == 1:
        out["selection"] = model.selection(X)
    out.update(_info(model))
    return out


def _threads(n: int):
    class _T:
        def __enter__(self):
            self.n = torch.get_num_threads()
            torch.set_num_threads(n)

        def __exit__(self, *exc):
            torch.set_num_threads(self.n)

    return _T()


def _toy(policy, n, trials, seed, **kw):
    train = toy.generate(policy, n, trials=trials, seed=seed, **kw)
    test = toy.generate(policy, n, trials=trials, seed=seed + 100, theta=train.theta, **kw)
    return train, test


@case
def toy_single():
    out = {}
    with _threads(1):
        for p in toy.POLICIES:
            tr, te = _toy(p, 150, 1, 3)
            m = tc.learn_constraints(tr.X[0], tr.U[0])
            out.update({f"{p}.{k}": v for k, v in _outputs(m, te.X[0]).items()})
    return out


@case
def toy_batch_split():
    """Table I-shaped batch on two threads: ``workers="auto"`` splits it over threads."""
    with _threads(2):
        Xs, Us, Xt = [], [], []
        for p in toy.POLICIES:
            tr, te = _toy(p, 150, 12, 5)
            Xs.append(tr.X), Us.append(tr.U), Xt.append(te.X)
        m = tc.learn_constraints(torch.cat(Xs), torch.cat(Us))
        return _outputs(m, torch.cat(Xt))


@case
def toy_batch_one_solve():
    with _threads(2):
        tr, te = _toy("sinusoidal", 150, 6, 7)
        m = tc.learn_constraints(tr.X, tr.U, workers=1)
        return _outputs(m, te.X)


@case
def refine():
    out = {}
    with _threads(1):
        tr, te = _toy("sinusoidal", 150, 5, 9)
        m = tc.learn_constraints(tr.X, tr.U, refine="eq10", method="paper")
        out.update({f"plain.{k}": v for k, v in _outputs(m, te.X).items()})
        groups = torch.arange(150) // 10
        m = tc.learn_constraints(tr.X, tr.U, refine="eq10", method="paper", groups=groups, ns_basis=25)
        out.update({f"groups.{k}": v for k, v in _outputs(m, te.X).items()})
    return out


@case
def state_dependent_ridge_auto():
    with _threads(1):
        kw = dict(constraint="state_dependent")
        tr = toy.generate("linear", 300, trials=3, seed=21, **kw)
        te = toy.generate("linear", 300, trials=3, seed=22, **kw)
        out = {
            f"auto.{k}": v
            for k, v in _outputs(
                tc.learn_constraints(tr.X, tr.U, row_ridge="auto", method="paper"), te.X
            ).items()
        }
        m = tc.learn_constraints(tr.X, tr.U, row_ridge="auto", method="paper", row_model="rbf")
        out.update({f"rbf.{k}": v for k, v in _outputs(m, te.X).items()})
        m = tc.learn_constraints(tr.X, tr.U, row_ridge=1e-4, ns_basis=25)
        out.update({f"fixed.{k}": v for k, v in _outputs(m, te.X).items()})
    return out


def _arm(selection, n_traj, seed):
    arm = PlanarArm()
    return (
        arm,
        arm.generate(selection, n_traj=n_traj, n_steps=40, seed=seed),
        arm.generate(selection, n_traj=4, n_steps=40, seed=seed + 1),
    )


def _arm_batch(n_traj=20, seeds=(11, 12)):
    """Table II-shaped: the three task spaces, two data sets each, as one batch."""
    arm = PlanarArm()
    sels = ("xz", "xpsi", "zpsi")
    tr = [arm.generate(s, n_traj=n_traj, n_steps=50, seed=k) for s in sels for k in seeds]
    te = [arm.generate(s, n_traj=4, n_steps=50, seed=k + 100) for s in sels for k in seeds]
    stack = lambda ds, f: torch.stack([getattr(d, f) for d in ds])  # noqa: E731
    return stack(tr, "X"), stack(tr, "U"), tr[0].traj, stack(te, "X")


@case
def arm_alg2():
    """Constant and "mixed" rows chosen per problem (Table II's "learn a")."""
    with _threads(1):
        X, U, groups, Xt = _arm_batch()
        return _outputs(tc.learn_constraints(X, U, groups=groups, ns_basis=40, constraint_basis=20), Xt)


@case
def arm_ridges():
    out = {}
    with _threads(1):
        X, U, groups, Xt = _arm_batch(seeds=(11,))
        m = tc.learn_constraints(
            X, U, groups=groups, ns_basis=40, constraint_basis=20, row_ridge="auto", method="paper"
        )
        out.update({f"auto.{k}": v for k, v in _outputs(m, Xt).items()})
        m = tc.learn_constraints(
            X[:1], U[:1], groups=groups, ns_basis=40, constraint_basis=20, row_ridge=1e-4
        )
        out.update({f"fixed.{k}": v for k, v in _outputs(m, Xt[:1]).items()})
    return out


@case
def arm_alg1_policy():
    out = {}
    with _threads(1):
        arm, tr, te = _arm("xpsi", 12, 13)

        def phi(q):
            return arm.task(q)[1]

        m = tc.learn_constraints(tr.X, tr.U, ns_basis=30, features=phi, groups=tr.traj, policy="rbf")
        out.update({f"alg1.{k}": v for k, v in _outputs(m, te.X).items()})
        m = tc.learn_constraints(
            tr.X, tr.U, ns_basis=30, constraint_basis=10, groups=tr.traj, policy="mlp", policy_basis=10
        )
        out.update({f"mlp.{k}": v for k, v in _outputs(m, te.X).items()})
        m.fit_policy(tr.X, policy="rbf", policy_basis=20)
        out["refit_policy"] = m.policy(te.X)
    return out


@case
def arm_subsampled_large_n():
    """Model selection on a subsample, every kept row polished on all points."""
    with _threads(1):
        X, U, groups, Xt = _arm_batch()
        m = tc.learn_constraints(
            X, U, groups=groups, ns_basis=40, constraint_basis=20, select_points=600, polish_iter=10
        )
        return _outputs(m, Xt)


@case
def ar10_shaped():
    with _threads(1):
        hand = AR10Hand()
        tr, te = hand.generate(n_traj=10, n_steps=30, seed=3), hand.generate(n_traj=3, n_steps=30, seed=4)
        m = tc.learn_constraints(
            tr.X, tr.U, ns_basis=20, constraint_basis=10, groups=tr.traj, max_rank=3, row_restarts=2
        )
        return _outputs(m, te.X)


@case
def options():
    """Options off the default path, each on a small toy problem."""
    out = {}
    with _threads(1):
        tr, te = _toy("limit_cycle", 120, 2, 23)
        variants = {
            "lbfgs": dict(solver="lbfgs", ns_basis=9, constraint_basis=4, max_iter=20),
            "eq10rows": dict(objective="eq10"),
            "constant": dict(state_dependent=False),
            "halving": dict(select_keep=2),
            "folds": dict(ns_folds=3),
            "nsauto": dict(ns_basis="auto"),
            "rowconst": dict(row_model="constant"),
            "rowmixed": dict(row_model="mixed", max_rank=2),
            "given_uns": dict(null_space_component=tr.u_ns),
            "float32": dict(dtype=torch.float32),
            "kmeans": dict(centres="kmeans", ns_basis=12, constraint_basis=8),
            "cells": dict(centres="cells"),
            "width": dict(ns_width=0.7, constraint_width=1.4),
        }
        for name, kw in variants.items():
            m = tc.learn_constraints(tr.X, tr.U, **kw)
            Xt = te.X.to(m.dtype)
            out.update({f"{name}.{k}": v for k, v in _outputs(m, Xt).items()})
        # rank 0 and full rank: u = pi everywhere, u = b only
        X = tr.X[0]
        m = tc.learn_constraints(X, tr.pi[0])
        out.update({f"rank0.{k}": v for k, v in _outputs(m, te.X[0]).items()})
        m = tc.learn_constraints(X, tr.u_ts[0] + 1e-3 * torch.sin(7 * X))
        out.update({f"full.{k}": v for k, v in _outputs(m, te.X[0]).items()})
    return out


@case
def logged():
    """A run with a tensorboard writer: the solver histories the trainer records."""
    with _threads(1), tempfile.TemporaryDirectory() as d:
        tr, te = _toy("sinusoidal", 150, 2, 29)
        m = tc.learn_constraints(
            tr.X, tr.U, log_dir=d, run_name="snap", row_ridge="auto", refine="eq10", method="paper"
        )
        out = _outputs(m, te.X)
        arm, tra, tea = _arm("xz", 8, 31)
        m = tc.learn_constraints(
            tra.X, tra.U, ns_basis=20, constraint_basis=10, groups=tra.traj, log_dir=d, select_points=200
        )
        out.update({f"arm.{k}": v for k, v in _outputs(m, tea.X).items()})
        return out


@case
def ensemble():
    with _threads(1):
        tr, te = _toy("limit_cycle", 150, 1, 37)
        ens = tc.learn_ensemble(tr.X[0], tr.U[0], members=3)
        return {
            "projection": ens.projection(te.X[0]),
            "constraint": ens.constraint(te.X[0]),
            "u_ns": ens.null_space_component(te.X[0]),
            "spread": ens.spread(te.X[0]),
        }


def run(names) -> dict:
    snap = {}
    for name in names:
        t0 = time.perf_counter()
        for k, v in CASES[name]().items():
            snap[f"{name}/{k}"] = v.detach().cpu().clone() if isinstance(v, torch.Tensor) else v
        print(f"{name}: {time.perf_counter() - t0:.1f} s", file=sys.stderr, flush=True)
    return snap


def _same(a: torch.Tensor, b: torch.Tensor) -> bool:
    if a.shape != b.shape or a.dtype != b.dtype:
        return False
    if a.dtype.is_floating_point:
        both_nan = torch.isnan(a) & torch.isnan(b)
        return bool(((a == b) | both_nan).all()) and bool((torch.signbit(a) == torch.signbit(b)).all())
    return bool(torch.equal(a, b))


def compare(before: dict, after: dict) -> list[str]:
    diffs = []
    for k in sorted(set(before) | set(after)):
        if k not in after or k not in before:
            diffs.append(f"{k}: only {'before' if k in before else 'after'}")
            continue
        a, b = before[k], after[k]
        if not _same(a, b):
            if a.shape == b.shape and a.dtype.is_floating_point and a.dtype == b.dtype:
                d = (a - b).abs().nan_to_num(math.inf).max()
                diffs.append(f"{k}: max |diff| {float(d):.3g}")
            else:
                diffs.append(f"{k}: {tuple(a.shape)} {a.dtype} vs {tuple(b.shape)} {b.dtype}")
    return diffs


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("mode", choices=("save", "compare", "list"))
    ap.add_argument("file", nargs="?")
    ap.add_argument("--cases", default=None, help="comma-separated case names (default: all)")
    ap.add_argument(
        "--method",
        default=None,
        help="the method of every fit that names none (e.g. 'paper', to compare with snapshots "
        "taken when it was the default)",
    )
    args = ap.parse_args(argv)
    if args.method is not None:
        fit = tc.learn_constraints
        tc.learn_constraints = lambda *a, **kw: fit(*a, **{"method": args.method, **kw})
    if args.mode == "list":
        print("\n".join(CASES))
        return 0
    if args.file is None:
        ap.error("give the snapshot FILE")
    names = list(CASES) if args.cases is None else args.cases.split(",")
    print(f"torch_constraints from {tc.__file__}", file=sys.stderr)
    snap = run(names)
    if args.mode == "save":
        torch.save(snap, args.file)
        print(f"saved {len(snap)} arrays to {args.file}")
        return 0
    before = torch.load(args.file, weights_only=True)
    before = {k: v for k, v in before.items() if k.split("/")[0] in names}
    diffs = compare(before, snap)
    for d in diffs:
        print(d)
    print(f"{len(snap)} arrays compared: {'identical to the bit' if not diffs else f'{len(diffs)} differ'}")
    return 1 if diffs else 0


if __name__ == "__main__":
    sys.exit(main())
