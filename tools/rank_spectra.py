"""The closed form's per-candidate predictability spectra, and what two rank rules read off them.

Why this exists: ``general.md``'s 3-D nonlinear case per trajectory (trial 1 of 10-step
roll-outs, trial 7 of 40-step ones) reads rank 2 where the truth is 1. This tool records the
spectrum ``rho`` of every candidate basis that :class:`ConstantRows` scores (optionally also of
ridge regressions on the same bases) and replays the reading with

* ``gap``: the library's rule (:func:`null_dimension`: the largest admissible gap), and
* ``fewest``: the fewest task rows, i.e. the largest admissible split whose gap is at least 4x.

It prints per case the ranks each rule reads, and how many candidates clearly read rank 1
under ``fewest`` (right for the constant case, wrong for the arm). The finding (DESIGN_NOTES,
"Null spaces of any dimension"): ridge candidates plus ``fewest`` fix the two constant trials
but read rank 1 on Table II's state-dependent rank-2 arm, whose constant spectra have the same
shape.

    python tools/rank_spectra.py [--ridge] [--cases 3n arm toy]
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))

import torch_constraints.learn.constant as C  # noqa: E402
from torch_constraints.learn.splits import selection_points  # noqa: E402
from torch_constraints.learn.step1 import normalise  # noqa: E402
from torch_constraints.systems import toy  # noqa: E402
from torch_constraints.systems.planar_arm import PlanarArm  # noqa: E402

#: ridge strengths (times the largest squared singular value of the features)
LAMBDAS = (1e-4, 1e-3, 1e-2)


def ridge_heldout(beta, U, groups, lam):
    """Leave-one-out (or -group-out) residuals ``(B, N, Q)`` of the ridge fit of ``U`` on ``beta``."""
    Uu, S, _ = torch.linalg.svd(beta, full_matrices=False)
    d = S**2 / (S**2 + lam * S[:, :1] ** 2)
    R = U - Uu @ (d[..., None] * (Uu.transpose(1, 2) @ U))
    if groups is None:
        return R / (1 - (Uu.square() * d[:, None]).sum(-1)).clamp_min(1e-12)[..., None]
    out = R.clone()
    order = torch.argsort(groups, stable=True)
    for idx in order.split(torch.unique_consecutive(groups[order], return_counts=True)[1].tolist()):
        Ug = Uu[:, idx]
        eye = torch.eye(len(idx), dtype=U.dtype)
        out[:, idx] = torch.linalg.solve(eye - (Ug * d[:, None]) @ Ug.transpose(1, 2), R[:, idx])
    return out


def spectra(X, U, groups, centres: str, ridge: bool):
    """``(rho (K, B, Q), rank (B,))``: every candidate's spectrum and the library's reading."""
    Un, _ = normalise(U)
    B, N, Q = U.shape
    sub = selection_points(N, 2500, 0, groups, U.device)
    Cs, extra = [], []
    pencil, heldout = C._pencil, C.loo_residuals

    def record_pencil(Cm, G):
        Cs.append((Cm, G))
        return pencil(Cm, G)

    def record_heldout(beta, Y, g):
        if ridge:
            for lam in LAMBDAS:
                R = ridge_heldout(beta, Y, g, lam)
                extra.append(R.transpose(1, 2) @ R)
        return heldout(beta, Y, g)

    C._pencil, C.loo_residuals = record_pencil, record_heldout
    try:
        cf = C.ConstantRows(centres, 0).fit(X, Un, groups, Q, 0, sub=sub)
    finally:
        C._pencil, C.loo_residuals = pencil, heldout
    G = Cs[-1][1]  # the last call: the picked candidate's own spectrum, against G (B, Q, Q)
    mats = [c.view(-1, B, Q, Q) for c, _ in Cs[:-1]] + [c.view(-1, B, Q, Q) for c in extra]
    allC = torch.cat(mats)
    rho = torch.stack([pencil(c, G)[0] for c in allC])
    return rho, cf.rank


def fewest(rho):
    """``(k, ambiguous)``: the largest admissible split with a gap of at least 4x."""
    B, Q = rho.shape
    r, gaps = C._split_gaps(rho)
    ok = torch.ones_like(gaps, dtype=torch.bool)
    ok[:, 1:] &= r <= math.log(C.NULL_MAX)
    ok[:, :Q] &= r >= math.log(C.TASK_MIN)
    score = torch.where(ok, gaps, -math.inf)
    idx = torch.arange(Q + 1)[None].expand(B, -1)
    big = torch.where(score >= math.log(4), idx, -1).amax(1)
    k = torch.where(big >= 0, big, score.argmax(1))
    best = score.gather(1, k[:, None])[:, 0]
    above = torch.where(idx > k[:, None], score, -math.inf).amax(1)
    return k, (best < math.log(4)) | (above > 0.5 * best)


def read(rho, rule):
    """The cross-candidate reading of :meth:`ConstantRows.fit` (the most null directions of a
    clear reading; ambiguous readings only where none is clear) under ``rule``: rank ``(B,)``."""
    K, B, Q = rho.shape
    reads = [rule(rho[c]) for c in range(K)]
    k = torch.stack([r[0] for r in reads])
    amb = torch.stack([r[-1] for r in reads])
    counts = ~amb | ~(~amb).any(0)
    return Q - torch.where(counts, k, -1).amax(0)


def cases(names):
    from general import constant_case

    if "3n" in names:
        for steps in (10, 40):
            tr, _, S, o = constant_case(3, 1, "nonlinear", "trajectory", 10, steps)
            yield f"3-D nonlinear, {steps}-step roll-outs", tr["X"], tr["U"], o["groups"], S, "auto"
    if "arm" in names:
        arm = PlanarArm()
        for sel in ("xz", "xpsi", "zpsi"):
            tr = [arm.generate(sel, 50, 50, seed=2 * i) for i in range(10)]
            X, U = torch.stack([d.X for d in tr]), torch.stack([d.U for d in tr])
            yield f"arm {sel} (Table II data)", X, U, tr[0].traj, 2, "kmeans"
    if "toy" in names:
        for pol in toy.POLICIES:
            d = toy.generate(pol, 150, trials=50, seed=toy.POLICIES.index(pol))
            yield f"Table I {pol}", d.X, d.U, None, 1, "auto"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--ridge", action="store_true", help="add ridge regressions as candidates")
    ap.add_argument("--cases", nargs="+", default=["3n", "arm"], choices=["3n", "arm", "toy"])
    args = ap.parse_args(argv)
    torch.set_num_threads(2)
    cols = "case | true rank | library (gap) | fewest task rows | candidates clearly reading rank 1 (fewest)"
    print(f"| {cols} |")
    print("|---|---|---|---|---|")
    for name, X, U, groups, S, centres in cases(args.cases):
        rho, lib = spectra(X, U, groups, centres, args.ridge)
        gap = read(rho, C.null_dimension)
        assert args.ridge or torch.equal(gap, lib), "the replay must match the library"
        few = read(rho, fewest)
        Q = rho.shape[-1]
        n = []
        for b in range(rho.shape[1]):
            k, amb = fewest(rho[:, b])
            n.append(int(((k == Q - 1) & ~amb).sum()))
        print(f"| {name} | {S} | {gap.tolist()} | {few.tolist()} | {n} of {rho.shape[0]} |", flush=True)


if __name__ == "__main__":
    main()
