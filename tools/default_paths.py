"""Table II's calls under the default ``method="joint"`` and ``method="paper"``: identical to the bit.

Table II (``experiments/table2.py``) runs step 1 alone (``max_rank=0``) and then the rows of
both algorithms on that given u_ns; the default runs the paper's steps as written for such
calls, so the table needs no re-making when only the default method changes. This checks it
on trials 0-1 of the (x, z) task space (about 4 minutes on one thread)::

    python tools/default_paths.py
"""

import sys
import time

import torch

import torch_constraints as tc
from torch_constraints.systems.planar_arm import PlanarArm


def main() -> int:
    torch.set_default_dtype(torch.float64)
    torch.set_num_threads(1)
    arm = PlanarArm()
    groups = torch.arange(2500) // 50
    for sel in ["xz"]:
        tr = [arm.generate(sel, 50, 50, seed=2 * i) for i in range(2)]
        X = torch.stack([t.X for t in tr])
        U = torch.stack([t.U for t in tr])
        out = {}
        for method in ("paper", "joint"):
            t0 = time.time()
            ns = tc.learn_constraints(
                X, U, ns_basis=100, centres="kmeans", max_rank=0, groups=groups, method=method
            )
            U_ns = ns.null_space_component(X)
            common = dict(null_space_component=U_ns, centres="kmeans", groups=groups, method=method)
            a = tc.learn_constraints(X, U, constraint_basis=50, **common)
            lam = tc.learn_constraints(X, U, features=lambda q: arm.task(q)[1], constraint_basis=16, **common)
            out[method] = (U_ns, a.projection(X), lam.projection(X))
            print(method, "%.0f s" % (time.time() - t0), flush=True)
        same = [torch.equal(p, j) for p, j in zip(out["paper"], out["joint"], strict=True)]
        print(sel, "identical (u_ns, learn a, learn λ):", same)
        if not all(same):
            return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
