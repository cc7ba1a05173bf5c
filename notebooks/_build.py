"""Write (and execute in place) the tutorial notebooks of ``notebooks/``.

    python notebooks/_build.py              # write all four, execute them, save with outputs
    python notebooks/_build.py 02 03        # only the notebooks whose names start with these
    python notebooks/_build.py --no-execute # write them without outputs

The notebooks are generated from the cell sources below (edit here, not in the ``.ipynb``), then
executed with ``nbclient`` in ``notebooks/`` (their working directory) with one torch thread
(``OMP_NUM_THREADS=1``, set here for the kernel unless already set), and saved with outputs.
Each must run in under 60 s on a 2-core CPU; the time of each is printed.
"""

from __future__ import annotations

import argparse
import os
import sys
import textwrap
import time
from pathlib import Path

import nbformat
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

HERE = Path(__file__).resolve().parent


def md(text: str):
    return new_markdown_cell(textwrap.dedent(text).strip("\n"))


def code(text: str):
    return new_code_cell(textwrap.dedent(text).strip("\n"))


SETUP = """
import math
import time

import matplotlib.pyplot as plt
import torch

import torch_constraints as tc

%config InlineBackend.figure_formats = ["png"]
plt.rcParams.update({"figure.dpi": 72, "font.size": 9})
torch.set_printoptions(precision=4)
"""

# ============================================================================ 01 quick start
NB01 = [
    md(
        r"""
        # 1 · Quick start: the 2-D toy system (§IV-A, Table I)

        Observations follow the operational-space law

        $$u = A(x)^+ b(x) + N(x)\,\pi(x), \qquad N = I - A^+A .$$

        In the toy system of the paper the state $x \in [-1, 1]^2$ and the action $u \in \mathbb{R}^2$;
        the constraint is one unit row $A = a^\top = (\cos\theta, \sin\theta)$, the task policy is
        $b = 0.1\,(r^* - a^\top x)$ with a random $r^*$ per point, and the null-space policy $\pi$ is a
        limit cycle. Only $(x, u)$ is given to the learner; $A$, $b$, $N$ and $\pi$ are unknown.

        This notebook: generate 150 points → learn (steps 1–3) → check the rank and the errors of
        eq. (14)–(16) → plot → 50 trials in one batched call → save and load.
        """
    ),
    code(SETUP + "\nfrom torch_constraints.systems import toy"),
    md(
        """
        ## Data

        `toy.generate` returns batched data `(trials, N, ·)` with the ground truth of every point
        (`A`, `N`, `pi`, `u_ns`, `u_ts`, `b`); `[0]` takes the first (only) trial. The test set uses
        the same constraint angle θ but new states.
        """
    ),
    code(
        """
        train = toy.generate("limit_cycle", n_points=150, seed=0)[0]
        test = toy.generate("limit_cycle", n_points=150, seed=1, theta=train.theta)[0]
        print(f"X {tuple(train.X.shape)}, U {tuple(train.U.shape)}, dtype {train.X.dtype}")
        print(f"true constraint angle θ = {math.degrees(train.theta):.2f}°, a = {train.A[0, 0].tolist()}")
        """
    ),
    md(
        """
        ## Learn

        One call runs the three steps of the paper:

        1. **eq. (6)**: the null-space component $\\tilde u_{ns}(x) = W^\\top\\beta(x)$ (16 normalised
           Gaussian RBFs on a 4 × 4 grid, `ns_basis=16`);
        2. **Algorithm 2**: rows of $\\tilde A$, one at a time, as unit vectors from spherical angles
           (eq. 13) fitted by eq. (8);
        3. **eq. (10)**: a row is kept only while eq. (10) falls — this gives the rank.

        Inputs may be tensors or numpy arrays; the computation is float64 and fully seeded (`seed=0`).
        """
    ),
    code(
        """
        t0 = time.perf_counter()
        model = tc.learn_constraints(train.X, train.U)
        print(f"{model} in {time.perf_counter() - t0:.2f} s")
        print("rank:", model.rank)
        """
    ),
    md(
        """
        ## Errors (eq. 14–16)

        With ground truth, `tc.evaluate` returns the rank and the normalised errors the truth allows:
        **NPPE** (eq. 14, needs the true `N` and `pi`), **NPOE** (eq. 15) and **NNCE** (eq. 16, needs the
        true `u_ns`). Each is a mean over the points divided by $\\sigma_u^2$, the total variance of the
        observed `U`. The paper's Table I reports them ×10⁻².
        """
    ),
    code(
        """
        errs = tc.evaluate(model, test.X, test.U, N=test.N, pi=test.pi, u_ns=test.u_ns)
        for k, v in errs.items():
            print(f"{k:5s} {float(v):.3e}")
        """
    ),
    md(
        r"""
        The same NPPE by hand — with the metric function `tc.nppe`, and from its definition
        $\mathrm{NPPE} = \frac{1}{N\sigma_u^2}\sum_{n=1}^{N} \lVert N_n\pi_n - \tilde N_n\pi_n\rVert^2$ over the
        $N$ test points, where $N_n$ is the true projection at point $n$ and
        $\tilde N = I - \tilde A^+\tilde A$ (eq. 3) is `model.projection`:
        """
    ),
    code(
        """
        N_learnt = model.projection(test.X)  # (150, 2, 2), eq. (3)
        nppe_fn = tc.nppe(test.N, N_learnt, test.pi, test.U)
        sigma2 = (test.U - test.U.mean(0)).square().sum(-1).mean()  # total variance of U
        err = (test.N - N_learnt) @ test.pi.unsqueeze(-1)
        nppe_manual = err.square().sum((-2, -1)).mean() / sigma2
        print(f"tc.evaluate {float(errs['NPPE']):.6e}\\ntc.nppe     {float(nppe_fn):.6e}\\nby hand     {float(nppe_manual):.6e}")
        """
    ),
    md(
        """
        ## Learnt vs true

        A row of $A$ is defined only up to its sign (and the rows of a rank-$S$ constraint only up to a
        rotation among themselves): compare directions, or compare projections $N$.
        """
    ),
    code(
        """
        a_true = test.A[0, 0]
        a_learnt = model.constraint(test.X)[0, 0]  # constant here: the row model chose constant rows
        angle = math.degrees(math.acos(min(1.0, abs(float(a_true @ a_learnt)))))
        print(f"true a   {a_true.tolist()}\\nlearnt a {a_learnt.tolist()}\\nangle between them: {angle:.2e}°")
        """
    ),
    code(
        """
        n = 80  # a subset of the test points, for legibility
        X, U, u_true, u_ns = test.X[:n], test.U[:n], test.u_ns[:n], model.null_space_component(test.X[:n])
        fig, (ax, ax2) = plt.subplots(1, 2, figsize=(9, 4), gridspec_kw={"width_ratios": [1.2, 1]})
        kw = dict(angles="xy", scale_units="xy", scale=4)
        ax.quiver(X[:, 0], X[:, 1], U[:, 0], U[:, 1], color="0.7", width=0.004, label="observed u", **kw)
        ax.quiver(X[:, 0], X[:, 1], u_true[:, 0], u_true[:, 1], color="k", width=0.007, label="true $u_{ns}$", **kw)
        ax.quiver(X[:, 0], X[:, 1], u_ns[:, 0], u_ns[:, 1], color="tab:red", width=0.0025, label="learnt $\\\\tilde u_{ns}$", **kw)
        for v, c, lab in ((a_true, "k", "true a"), (a_learnt, "tab:red", "learnt row of $\\\\tilde A$")):
            ax.plot([-1.3 * v[0], 1.3 * v[0]], [-1.3 * v[1], 1.3 * v[1]], c, lw=2, ls="--" if c == "k" else ":", label=lab)
        ax.set(aspect="equal", xlim=(-1.3, 1.3), ylim=(-1.3, 1.3), xlabel="$x_1$", ylabel="$x_2$",
               title="test points: $u$, $u_{ns}$ and the constraint direction")
        ax.legend(fontsize=7, loc="lower left")

        e10 = model.eq10  # eq. (10) after 0, 1, 2 rows (training data, normalised units)
        rows = torch.arange(len(e10))
        ax2.semilogy(rows, e10, "o-")
        ax2.semilogy([model.rank], [e10[model.rank]], "s", ms=14, mfc="none", color="tab:red", label="kept rank")
        ax2.set(xticks=rows.tolist(), xlabel="rows s of $\\\\tilde A$", ylabel="eq. (10)", title="rank selection (§III-C)")
        ax2.legend()
        fig.tight_layout()
        print("eq. (10) after 0, 1, 2 rows:", e10)
        """
    ),
    md(
        """
        The right panel is step 3: eq. (10) drops by orders of magnitude with the first row and rises
        with a second one (a second row would also remove the null-space motion), so the rank is 1.

        ## 50 trials in one call

        A 3-D input `(B, N, P)` is `B` independent problems, solved together by one batched
        Levenberg–Marquardt run (each problem with its own damping and stopping). This is the
        limit-cycle row of Table I: 50 trials, each with its own random θ.
        """
    ),
    code(
        """
        batch = toy.generate("limit_cycle", n_points=150, trials=50, seed=2)
        batch_test = toy.generate("limit_cycle", n_points=150, trials=50, seed=3, theta=batch.theta)
        t0 = time.perf_counter()
        models = tc.learn_constraints(batch.X, batch.U)
        print(f"{len(models)} problems in {time.perf_counter() - t0:.1f} s")
        print("ranks:", models.ranks.tolist())
        print("correct rank (1):", f"{(models.ranks == 1).double().mean():.0%}")
        """
    ),
    code(
        """
        e = tc.evaluate(models, batch_test.X, batch_test.U, N=batch_test.N, pi=batch_test.pi, u_ns=batch_test.u_ns)
        paper = {"NNCE": "0.08 ± 0.02", "NPPE": "0.001 ± 0.002", "NPOE": "0.001 ± 0.002"}  # Table I, ×10⁻²
        print("test errors ×10⁻², mean ± s.d. (median) over 50 trials;  paper")
        for k in ("NNCE", "NPPE", "NPOE"):
            v = e[k] * 100
            print(f"{k}: {v.mean():.2e} ± {v.std():.2e} ({v.median():.2e});  {paper[k]}")
        one = models[3]  # problem 3 alone: an ordinary single-problem model
        print(one, "angle θ of trial 3:", f"{math.degrees(batch.theta[3]):.1f}°")
        """
    ),
    md(
        r"""
        ## A constant constraint in closed form

        The toy's constraint does not depend on the state. `state_dependent=False` (the same as
        `constraint_basis=1`) learns constant rows, and then Algorithm 2 needs no iterations: eq. (10)
        becomes a trace, and the rank-$S$ row space that minimises it is spanned by the $S$ bottom
        eigenvectors of $\sum_n (\tilde u_{ns,n}\tilde u_{ns,n}^\top - \tilde u_{ts,n}\tilde u_{ts,n}^\top)$
        with $\tilde u_{ts} = u - \tilde u_{ns}$: one eigendecomposition per problem. Below, both row
        learners on the same step-1 $\tilde u_{ns}$ of the 50 trials (`null_space_component=`, so only
        the rows and the rank are timed). The default search settles on constant rows here as well, so
        the two agree; the closed form skips the iterations:
        """
    ),
    code(
        """
        U_ns = models.null_space_component(batch.X)  # step 1 of the 50 trials, (50, 150, 2)
        for name, kw in (("default row search", {}), ("state_dependent=False", {"state_dependent": False})):
            t0 = time.perf_counter()
            m = tc.learn_constraints(batch.X, batch.U, null_space_component=U_ns, **kw)
            secs = time.perf_counter() - t0
            v = tc.evaluate(m, batch_test.X, batch_test.U, N=batch_test.N, pi=batch_test.pi)["NPPE"] * 100
            print(f"{name:22s} rows in {secs:.3f} s, rank 1: {(m.ranks == 1).double().mean():.0%}, "
                  f"NPPE ×10⁻² {v.mean():.2e} ± {v.std():.2e} ({v.median():.2e})")
        """
    ),
    md(
        r"""
        ## The sinusoidal policy: a joint refit by eq. (10)

        Table I's hardest policy is the sinusoid: with 16 RBFs, eq. (6) learns $\tilde u_{ns}$ with a
        small *rotation* of the whole field (eq. 6 barely penalises it), and Algorithm 2's row
        follows. `refine="eq10"` re-estimates every constant constraint found by steps 1–3 together
        with $\tilde u_{ns}$, by minimising eq. (10) jointly: for a constant projector
        eq. (10) $= \sum_n \lVert \tilde N u_n - \tilde u_{ns,n}\rVert^2$, whose minimum over
        $\tilde u_{ns} = W^\top\beta$ is a least-squares fit, leaving $\tilde N$ as the bottom
        eigenvectors of $U^\top (I - H) U$ ($H$ the hat matrix of $\beta$). The RBF width and the
        grid's placement are chosen per problem by leave-one-out eq. (10); the rank stays step 3's.
        """
    ),
    code(
        """
        sin = toy.generate("sinusoidal", n_points=150, trials=50, seed=2)
        sin_test = toy.generate("sinusoidal", n_points=150, trials=50, seed=3, theta=sin.theta)
        for refine in ("none", "eq10"):
            t0 = time.perf_counter()
            m = tc.learn_constraints(sin.X, sin.U, refine=refine)
            secs = time.perf_counter() - t0
            v = tc.evaluate(m, sin_test.X, sin_test.U, N=sin_test.N, pi=sin_test.pi)["NPPE"] * 100
            print(f"refine={refine!r:7s} {secs:.1f} s, rank 1: {(m.ranks == 1).double().mean():.0%}, "
                  f"NPPE ×10⁻² median {v.median():.3g} (mean {v.mean():.3g}; paper 0.011 ± 0.017)")
        print("refitted problems:", int(m.train_info.refined.sum()), "of", len(m))
        """
    ),
    md(
        """
        ## Save and load

        `model.save` writes the model atomically; `tc.load` reads it back without running code from
        the file (`torch.load(weights_only=True)`). Predictions of the loaded model are identical.
        """
    ),
    code(
        """
        import tempfile
        from pathlib import Path

        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "toy_model.pt"
            model.save(path)
            same = tc.load(path)
            print(same, same.config)
            for name in ("projection", "constraint", "null_space_component"):
                print(name, "identical:", torch.equal(getattr(same, name)(test.X), getattr(model, name)(test.X)))
        """
    ),
    md(
        """
        Next: [02_three_link_arm](02_three_link_arm.ipynb) — a robot arm from its URDF, and using the
        learnt constraint with a new task.
        """
    ),
]

# ============================================================================ 02 arm
NB02 = [
    md(
        r"""
        # 2 · The planar three-link arm (§IV-B, Table II, Fig. 5)

        State $x = q \in \mathbb{R}^3$ (joint angles), action $u = \dot q$. The task coordinates of the
        end effector are $r = (x, z, \psi)$ with Jacobian $J(q)$ (3 × 3). A task controls two of them,
        chosen by a selection $\Lambda$, so the constraint is $A(q) = \Lambda J(q)$ (2 × 3), the task
        policy is $b = K(r^*_{sel} - r_{sel})$ and the null-space policy $\pi = -q$ (comfort posture 0).

        This notebook: URDF → forward kinematics and Jacobian → data for the task space $(x, z)$ →
        **learn a** (Algorithm 2: rows of $\tilde A$ as RBF functions of the state) and **learn λ**
        (Algorithm 1: a selection $\tilde\Lambda$ of the Jacobian rows $x, z, \psi$) → NPPE → a new task
        in the learnt task space: reach the unseen target $r' = (-1, 2)$.

        **Smaller than the paper, to run in well under a minute:** 20 + 20 trajectories × 50 steps
        (paper: 50 + 50), step 1 with 40 k-means RBFs (paper: 100), rows with 16 RBFs (paper: 50 for
        learn a), one trial. The paper-size results are in
        [`experiments/results/table2.md`](../experiments/results/table2.md) and
        [`fig5.md`](../experiments/results/fig5.md).
        """
    ),
    code(
        SETUP
        + """
from pathlib import Path

from torch_constraints import control
from torch_constraints.kinematics import KinematicChain
from torch_constraints.systems.planar_arm import PlanarArm, selection_rows
"""
    ),
    md(
        """
        ## Kinematics from the URDF

        `KinematicChain` parses the URDF (`yourdfpy`) and evaluates batched forward kinematics and
        geometric Jacobians with `pytorch-kinematics`. For a planar arm, `planar_task` gives
        $r = (x, z, \\psi)$ and its 3 × 3 Jacobian. A finite-difference check:
        """
    ),
    code(
        """
        URDF = Path("../urdf/planar_3link.urdf")  # links 1, 1, 0.5; joints about -y
        chain = KinematicChain(URDF, "end_effector")
        print("joints:", chain.joint_names)

        q = torch.tensor([[0.1, 1.6, 0.1], [0.5, -0.3, 1.0]], dtype=torch.float64)  # a batch of 2 states
        r, J = chain.planar_task(q)
        print("r = (x, z, ψ):\\n", r)
        print("J at q[0]:\\n", J[0])

        h = 1e-6
        J_fd = torch.stack([(chain.planar_task(q + h * e)[0] - chain.planar_task(q - h * e)[0]) / (2 * h)
                            for e in torch.eye(3, dtype=torch.float64)], dim=-1)
        print(f"max |J - finite differences| = {(J - J_fd).abs().max():.1e}")
        """
    ),
    md(
        """
        ## Data

        `PlanarArm` simulates the operational-space controller on that URDF (explicit Euler,
        Δt = 0.05): each trajectory starts near $q = (5°, 95°, 5°)$ and moves towards its own random
        target of the selected coordinates $(x, z)$, while $\\pi$ pulls the posture towards 0 in the null
        space. Every sample satisfies $u = A^+b + N\\pi$ and $Au = b$:
        """
    ),
    code(
        """
        arm = PlanarArm(URDF)
        train = arm.generate("xz", n_traj=20, n_steps=50, seed=0)
        test = arm.generate("xz", n_traj=20, n_steps=50, seed=1)
        print(f"train X {tuple(train.X.shape)}, U {tuple(train.U.shape)}, {int(train.traj.max()) + 1} trajectories")
        print(f"max |u - (A⁺b + Nπ)| = {(train.U - train.u_ts - train.u_ns).abs().max():.1e}")
        print(f"max |A u - b|        = {(train.A @ train.U.unsqueeze(-1) - train.b.unsqueeze(-1)).abs().max():.1e}")
        """
    ),
    md(
        """
        ## Learn a (Algorithm 2) and learn λ (Algorithm 1)

        Step 1 (eq. 6) is the same for both: it is fitted once, by the first call, and its $\\tilde u_{ns}$
        at the training points is passed to the second (`null_space_component=`). `groups=train.traj`
        makes every validation split hold out whole trajectories (neighbouring samples of one
        trajectory look alike). For learn λ, `features` gives the candidate rows $\\Phi(q)$: here the
        task Jacobian, rows $x, z, \\psi$, and the learnt constraint is $\\tilde A = \\tilde\\Lambda\\,\\Phi$.
        """
    ),
    code(
        """
        def phi(X):  # candidate rows: the task Jacobian (N, 3, 3), rows x, z, ψ
            return arm.task(X)[1]

        t0 = time.perf_counter()
        model_a = tc.learn_constraints(train.X, train.U, ns_basis=40, constraint_basis=16,
                                       centres="kmeans", groups=train.traj)
        t1 = time.perf_counter()
        model_l = tc.learn_constraints(train.X, train.U, features=phi, constraint_basis=16, centres="kmeans",
                                       groups=train.traj, null_space_component=model_a.null_space_component(train.X))
        t2 = time.perf_counter()
        print(f"learn a: {model_a} ({t1 - t0:.1f} s, steps 1-3)")
        print(f"learn λ: {model_l} ({t2 - t1:.1f} s, steps 2-3)")
        """
    ),
    md(
        """
        The learnt selection $\\tilde\\Lambda$ (2 × 3, orthonormal rows) should span the $x$ and $z$
        coordinates and give no weight to $\\psi$ — any rotation of the two true rows is as good:
        """
    ),
    code(
        """
        Lam = model_l.selection(test.X[:1])[0]
        print("Λ̃ =\\n", Lam)
        print(f"weight on ψ (norm of the third column): {Lam[:, 2].norm():.1e}")
        """
    ),
    md(
        """
        ## NPPE (eq. 14) on the test trajectories

        NNCE is the error of step 1 (shared); the learn λ model has no step-1 model of its own, so
        `tc.evaluate` gives no NNCE for it. For comparison, the paper's Table II for $(x, z)$ (×10⁻²,
        mean ± s.d. over 50 trials): NPPE 3.54 ± 2.29 for learn a, 0.30 ± 0.44 for learn λ; this
        library's results at paper settings are in [`table2.md`](../experiments/results/table2.md).
        """
    ),
    code(
        """
        for name, m in (("learn a", model_a), ("learn λ", model_l)):
            e = tc.evaluate(m, test.X, test.U, N=test.N, pi=test.pi, u_ns=test.u_ns)
            print(f"{name}: rank {int(e['rank'])}, " + ", ".join(
                f"{k} {100 * float(v):.3g}" for k, v in e.items() if k != "rank") + "  (×10⁻²)")
        """
    ),
    md(
        """
        ## A new task in the learnt task space (Fig. 5)

        The use of a learnt constraint: run a **new** task policy $b' = K(r' - r)$ in the same task space.
        From the start of training trajectory 0, roll out 50 steps towards the training-type target
        $r^* = (1, 0)$ and towards the unseen $r' = (-1, 2)$ (`nan`: ψ is not controlled), under

        * the true constraint: $u = A^+ b' + N\\pi$ with $A = \\Lambda J$, $b' = \\Lambda K (r' - r)$;
        * learn λ, **form (a)**: the same law with $\\tilde\\Lambda$ — $u = \\tilde A^+\\tilde\\Lambda K(r' - r) +
          \\tilde N\\pi$, $\\tilde A = \\tilde\\Lambda J$ (`control.selection_policy`);
        * learn a, **form (b)**: its rows have no task coordinates, so a controller acts through the
          full Jacobian and the learnt projection keeps the task part,
          $u = (I - \\tilde N) J^+ K(r' - r) + \\tilde N \\pi$ (`control.projected_policy`).
        """
    ),
    code(
        """
        nan = math.nan
        targets = torch.tensor([[1.0, 0.0, nan], [-1.0, 2.0, nan]], dtype=torch.float64)  # r*, r′
        start = train.q_traj[0, 0].expand(2, 3)
        policies = {
            "true": control.selection_policy(selection_rows("xz"), arm.task, targets, arm.gain, arm.null_space_policy),
            "learn a": control.projected_policy(model_a, arm.task, targets, arm.gain, arm.null_space_policy),
            "learn λ": control.selection_policy(model_l, arm.task, targets, arm.gain, arm.null_space_policy),
        }
        traj = {k: control.rollout(start, p, 50, arm.dt) for k, p in policies.items()}  # (2, 51, 3) each

        links = KinematicChain(URDF, ["link1", "link2", "link3", "end_effector"])
        def joints_xz(q):  # (T, 51, 3) -> (T, 51, 4, 2): shoulder, elbow, wrist, end effector in (x, z)
            return links.transforms(q.reshape(-1, 3))[..., :3, 3][..., [0, 2]].reshape(*q.shape[:2], 4, 2)
        pts = {k: joints_xz(v) for k, v in traj.items()}

        criterion = 0.02 * 2.5  # 2 % of the arm's reach
        print("end-effector distance to the true rollout (final / max over the path):")
        for k in ("learn a", "learn λ"):
            d = (pts[k][..., -1, :] - pts["true"][..., -1, :]).norm(dim=-1)
            for j, which in enumerate(("r* = (1, 0)", "r′ = (-1, 2)")):
                ok = "within" if d[j].max() <= criterion else "NOT within"
                print(f"  {k}, {which}: {d[j, -1]:.4f} / {d[j].max():.4f}  ({ok} {criterion})")
        """
    ),
    code(
        """
        fig, axes = plt.subplots(1, 2, figsize=(10, 4.2))
        style = {"true": ("k", "-"), "learn a": ("tab:blue", "--"), "learn λ": ("tab:red", ":")}
        for j, ax in enumerate(axes):
            p0 = pts["true"][j, 0]
            ax.plot(p0[:, 0], p0[:, 1], "-o", color="0.7", lw=4, ms=4, label="start")
            for k, (c, ls) in style.items():
                P = pts[k][j]
                ax.plot(P[:, -1, 0], P[:, -1, 1], ls, color=c, lw=1.5)
                ax.plot(P[-1, :, 0], P[-1, :, 1], ls, marker="o", color=c, lw=2, ms=3, label=f"{k} (final)")
            ax.plot(targets[j, 0], targets[j, 1], "*", color="tab:green", ms=14, label="target")
            ax.set(aspect="equal", xlim=(-2.1, 2.1), ylim=(-1.3, 2.6), xlabel="x", ylabel="z",
                   title=("training-type target r* = (1, 0)" if j == 0 else "unseen target r′ = (−1, 2)"))
            ax.grid(alpha=0.3)
        axes[0].legend(fontsize=7, loc="lower left")
        fig.tight_layout()
        """
    ),
    md(
        """
        **What this shows.** Both models have the right rank and follow the true rollout to the
        training-type target. Towards the unseen $r'$, the learn λ rollout stays on top of the true
        one, while the learn a rollout goes elsewhere and stops short of $r'$. The new task needs the
        constraint in postures the demonstrations never visited (below: the true $r'$ rollout ends far
        from every training state, compared with the spacing of the training states). Learn λ only
        has to find a selection of Jacobian rows, and $J(q)$ is known everywhere; learn a's rows are
        RBF functions of the state, fitted where the data are, and they extrapolate there. How much
        learn a misses depends on the data and settings: at paper settings
        ([`fig5.md`](../experiments/results/fig5.md)) the single learn a model ends 0.56 from the true
        rollout at $r'$ (2 % of the reach is 0.05), a six-seed ensemble of it (below) 0.011, and learn λ
        stays within 0.006 for every task space.
        """
    ),
    code(
        """
        for k in ("true", "learn a", "learn λ"):
            dist = torch.cdist(traj[k][1], train.X).min(dim=1).values  # joint-space distance to the nearest training state
            print(f"{k:8s} r′ rollout: final state {dist[-1]:.3f} rad from the nearest training state (max {dist.max():.3f})")
        gap = torch.cdist(train.X, train.X).fill_diagonal_(float("inf")).min(dim=1).values.median()
        print(f"(median distance between neighbouring training states: {gap:.3f} rad)")
        """
    ),
    md(
        """
        ## Learn a as a seed ensemble

        Off the training states a single learn a fit is one draw from a wide distribution: the same
        data with another `seed` (k-means centres, restarts, validation split) gives rows that
        agree on the data and turn differently away from it. `tc.learn_ensemble` learns the model
        with several seeds; the `tc.ConstraintEnsemble` it returns predicts with the projector
        nearest the mean of the members' $\\tilde N_k(x)$, and `control` replays through it like
        through a model. `ensemble.spread(q)` is the members' disagreement (about the sine of the
        angle between their null directions): large where the data say little.
        """
    ),
    code(
        """
        ens = tc.learn_ensemble(train.X, train.U, members=4, ns_basis=40, constraint_basis=16,
                                centres="kmeans", groups=train.traj)
        print(ens)
        runs = {f"seed {s}": m for s, m in enumerate(ens.members)} | {"ensemble": ens}
        print("end-effector distance to the true rollout at the end (r*, r′):")
        for k, m in runs.items():
            pol = control.projected_policy(m, arm.task, targets, arm.gain, arm.null_space_policy)
            d = (joints_xz(control.rollout(start, pol, 50, arm.dt))[..., -1, :] - pts["true"][..., -1, :]).norm(dim=-1)
            print(f"  {k:9s} {d[0, -1]:.4f}  {d[1, -1]:.4f}")
        print(f"spread on the training states: median {ens.spread(train.X).median():.3f}; "
              f"on the true r′ path: max {ens.spread(traj['true'][1]).max():.3f}")
        """
    ),
    md(
        """
        Here seed 0 — the learn a model above — misses $r'$ by far more than 2 % of the reach, the
        other seeds do not, and the ensemble ends closest of all; its members agree on the training
        states and part ways along the $r'$ path. Which seed misses is chance: on Fig. 5's data and
        settings single fits end within 2 % of the reach at $r'$ in about half of the trials, six-seed
        ensembles in all six measured ([`fig5_ensemble.md`](../experiments/results/fig5_ensemble.md)).
        """
    ),
    md(
        r"""
        ## Whole behaviour from data: learn π̃ too

        The rollouts above reuse the *true* null-space policy $\pi = -q$, as the paper does. With the
        learnt $\tilde N$ and step 1's $\tilde u_{ns}$, $\pi$ can be learnt from the same recording
        (constraint-consistent learning, Howard et al. 2009): `model.fit_policy(X)` fits
        $\tilde\pi(x) = W_\pi^\top\beta(x)$ (16 k-means RBFs) by

        $$\min_{W_\pi}\ \sum_n \lVert \tilde u_{ns,n} - \tilde N_n\,\tilde\pi(x_n)\rVert^2 + \text{ridge},$$

        one linear solve. The data show $\pi$ only through $N$: its part along the constraint (in the
        row space of $A$) is never observed, and the ridge keeps it small. Hence two errors
        (`tc.evaluate` with `N=`, `pi=`; ×10⁻², normalised by the variance of the true $\pi$):
        **NCPE** $=\lVert N(\pi - \tilde\pi)\rVert^2$, the error that shows in constrained motion, and
        **NUPE** $=\lVert \pi - \tilde\pi\rVert^2$, which includes the unobservable part and so stays large
        (here $\pi = -q$ varies little about a large mean, so even $\tilde\pi = N\pi$, exact in the null
        space and zero along the constraint, has a NUPE far above 1; it is printed for reference).
        The learn λ model has no step-1 model of its own: it gets learn a's $\tilde u_{ns}$. Then the
        rollouts use nothing but what was learnt: $\tilde A$ (or $\tilde N$) *and* $\tilde\pi$
        (`model.policy`, a callable $x \mapsto \tilde\pi$, in place of `arm.null_space_policy`).
        """
    ),
    code(
        """
        u_ns = model_a.null_space_component(train.X)
        t0 = time.perf_counter()
        model_a.fit_policy(train.X, policy="rbf", policy_basis=16, centres="kmeans")
        model_l.fit_policy(train.X, u_ns, policy="rbf", policy_basis=16, centres="kmeans")
        print(f"two policies fitted in {time.perf_counter() - t0:.2f} s")
        for name, m in (("learn a", model_a), ("learn λ", model_l)):
            e = tc.evaluate(m, test.X, test.U, N=test.N, pi=test.pi)
            print(f"{name}: NCPE {100 * float(e['NCPE']):.3g}, NUPE {100 * float(e['NUPE']):.3g}  (×10⁻²)")
        pi_ns = (test.N @ test.pi.unsqueeze(-1)).squeeze(-1)  # Nπ: exact in the null space, 0 along A
        print(f"for reference, π̃ = Nπ: NCPE 0, NUPE {100 * float(tc.nupe(test.pi, pi_ns)):.3g}  (×10⁻²)")

        policies_pi = {  # the same laws as above, with π̃ in place of the true π
            "learn a": control.projected_policy(model_a, arm.task, targets, arm.gain, model_a.policy),
            "learn λ": control.selection_policy(model_l, arm.task, targets, arm.gain, model_l.policy),
        }
        pts_pi = {k: joints_xz(control.rollout(start, p, 50, arm.dt)) for k, p in policies_pi.items()}
        print("final end-effector distance to the true-everything rollout, learnt π̃ (with the true π):")
        for k, P in pts_pi.items():
            d = (P[:, -1, -1] - pts["true"][:, -1, -1]).norm(dim=-1)
            d0 = (pts[k][:, -1, -1] - pts["true"][:, -1, -1]).norm(dim=-1)
            for j, which in enumerate(("r* = (1, 0)", "r′ = (-1, 2)")):
                print(f"  {k} + π̃, {which}: {d[j]:.4f}  ({d0[j]:.4f})")
        """
    ),
    code(
        """
        fig, axes = plt.subplots(1, 2, figsize=(10, 4.2))
        p0 = pts["true"][1, 0]
        for ax, k in zip(axes, policies_pi):
            ax.plot(p0[:, 0], p0[:, 1], "-o", color="0.7", lw=4, ms=4, label="start")
            curves = (("true A, N, π (final)", pts["true"], "k", "-"),
                      (f"{k}, true π", pts[k], "tab:blue", ":"),
                      (f"{k} + π̃ (all learnt)", pts_pi[k], "tab:red", "--"))
            for lab, P, c, ls in curves:
                ax.plot(P[1, :, -1, 0], P[1, :, -1, 1], ls, color=c, lw=1.5)
                ax.plot(P[1, -1, :, 0], P[1, -1, :, 1], ls, marker="o", color=c, lw=2, ms=3, label=lab)
            ax.plot(targets[1, 0], targets[1, 1], "*", color="tab:green", ms=14, label="target r′")
            ax.set(aspect="equal", xlim=(-2.1, 2.1), ylim=(-1.3, 2.6), xlabel="x", ylabel="z",
                   title=f"unseen target r′ = (−1, 2): {k} + π̃")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7, loc="lower left")
        fig.tight_layout()
        """
    ),
    md(
        """
        Next: [03_ar10_hand](03_ar10_hand.ipynb) — a hand whose constraint has fewer independent rows
        than it seems.
        """
    ),
]

# ============================================================================ 03 AR10
NB03 = [
    md(
        r"""
        # 3 · The AR10 hand pressing remote-control buttons (§IV-C, Fig. 6)

        State $q \in \mathbb{R}^4$: two thumb joints and two middle-finger joints of the AR10 hand
        (`urdf/ar10.urdf`), action $u = \dot q$. The thumb tip presses a point of a remote control
        (task policy $b = k\,(r^* - r_{thumb})$, the speed $k$ random per trajectory) while the middle
        finger settles to a comfort posture resting on the remote (null-space policy
        $\pi = -(q - q^*)$). The constraint selects the thumb-tip coordinates: $A = \Lambda J$ (3 × 4).

        This notebook: data → learn the constraint with Algorithm 2 → its rank is **2**, not 3 → press
        the *other* button (never a training target) under the learnt constraint.

        **Small data, to run in well under a minute:** 40 + 40 trajectories × 50 steps (paper: 100 +
        100), step 1 with 30 k-means RBFs and rows with 16 (paper: 50 and 50), one trial. The
        20-trial experiment is [`experiments/results/ar10.md`](../experiments/results/ar10.md).
        """
    ),
    code(
        SETUP
        + """
from matplotlib.patches import Rectangle

from torch_constraints import control
from torch_constraints.kinematics import KinematicChain
from torch_constraints.systems.ar10 import DEFAULT_URDF, JOINTS, AR10Hand
"""
    ),
    md(
        """
        ## The hand, the remote, and why the rank is 2

        Only the two thumb joints move the thumb tip, so $A = [J_{thumb}\\;0]$ has three rows but rank 2,
        and $N = I - A^+A = \\mathrm{diag}(0, 0, 1, 1)$ at every state. A correct $\\tilde A$ has two rows
        spanning the thumb joints.
        """
    ),
    code(
        """
        hand = AR10Hand()  # loads urdf/ar10.urdf
        print("q =", JOINTS)
        for name, c in hand.remote.buttons.items():
            print(f"button {name:4s} at {[round(v, 1) for v in (1e3 * c).tolist()]} mm (wrist frame)")
        q = hand.sample_start(3, torch.Generator().manual_seed(0))
        print("singular values of A at 3 random states:\\n", torch.linalg.svdvals(hand.constraint(q)))
        print("true N at the first:\\n", hand.projection(q)[0])
        """
    ),
    md(
        """
        ## Data and learning

        The training targets lie on the "temperature down" side of the keypad; the "up" button is
        13.6 mm beyond the nearest one. Algorithm 2 (no candidate rows), validation by trajectory:
        """
    ),
    code(
        """
        train = hand.generate(n_traj=40, n_steps=50, seed=0)
        test = hand.generate(n_traj=40, n_steps=50, seed=1)
        print(f"train X {tuple(train.X.shape)}, gains {train.gain.min():.2f} .. {train.gain.max():.2f}")

        t0 = time.perf_counter()
        model = tc.learn_constraints(train.X, train.U, ns_basis=30, constraint_basis=16,
                                     centres="kmeans", groups=train.traj)
        print(f"{model} in {time.perf_counter() - t0:.1f} s")
        print("eq. (10) after 0..4 rows:", model.eq10)
        """
    ),
    md(
        """
        Eq. (10) falls with the first two rows and rises with the third: rank 2. The errors are
        **absolute** here (as in `ar10.md`), and the learnt projection is $\\approx\\mathrm{diag}(0, 0, 1, 1)$:
        """
    ),
    code(
        """
        errs = tc.evaluate(model, test.X, test.U, N=test.N, pi=test.pi, u_ns=test.u_ns)
        print(", ".join(f"{k} {float(v):.2e}" for k, v in errs.items() if k != "rank"), "| rank", int(errs["rank"]))
        torch.set_printoptions(precision=4, sci_mode=False)
        print("learnt Ñ at a test state:\\n", model.projection(test.X[:1])[0])
        torch.set_printoptions(precision=4, sci_mode=None)
        """
    ),
    md(
        """
        **Caveat (step 1).** For this hand eq. (6) has a whole family of exact solutions: any projection
        of $u$ inside the middle-finger plane fits every point. The true $u_{ns}$ is the member of largest
        energy; a partial member makes the data look like a rank-3 task space. With less data than here
        (30 trajectories, same settings) the library's default step 1 returned such a member and the
        rank came out 3. The experiment script guards against it (wider RBFs, several seeds, the exact
        fit of largest energy): see "Why step 1 needs restarts" in
        [`ar10.md`](../experiments/results/ar10.md).

        ## Press the other button

        A new task policy drives the thumb tip to the ▲ (temperature up) button, 100 steps from every
        test start state, **form (b)** (`control.projected_policy`): a controller acts through the full
        6 × 4 Jacobian of both tips, $u' = J^+K(r' - r)$ with the middle tip's target `nan` (free), and the
        projection keeps the task part, $u = (I - \\tilde N)u' + \\tilde N\\pi$. With the true $N$ the same
        law is the true controller.
        """
    ),
    code(
        """
        button = hand.remote.buttons["up"]
        target = torch.cat([button, torch.full((3,), math.nan, dtype=torch.float64)])  # thumb tip; middle tip free
        q0 = test.q_traj[:, 0]  # 40 start states
        roll = {}
        for name, N_model in (("true", hand.projection), ("learnt", model)):
            pol = control.projected_policy(N_model, hand.task, target, 2.0, hand.null_space_policy)
            roll[name] = control.rollout(q0, pol, 100, hand.dt)  # (40, 101, 4)
        tips = {k: hand.chain.position(v.reshape(-1, 4)).reshape(*v.shape[:2], 6) for k, v in roll.items()}

        comfort = hand.chain.position(hand.q_comfort)[0, 3:]
        to_button = (tips["learnt"][:, -1, :3] - button).norm(dim=-1) * 1e3
        gap = (tips["learnt"][..., :3] - tips["true"][..., :3]).norm(dim=-1).max(dim=1).values * 1e3
        middle = (tips["learnt"][:, -1, 3:] - comfort).norm(dim=-1) * 1e3
        print(f"thumb tip to ▲ at the end (mm): median {to_button.median():.2e}, max {to_button.max():.2e}")
        print(f"thumb-tip gap learnt vs true rollout, max over the path (mm): median {gap.median():.2e}, max {gap.max():.2e}")
        print(f"middle tip to its comfort position at the end (mm): median {middle.median():.2f}, max {middle.max():.2f}")
        print(f"within 2 mm of ▲: {(to_button <= 2).double().mean():.0%} of {len(q0)} rollouts")
        """
    ),
    code(
        """
        fingers = ("index", "middle", "ring", "little")
        thumb = ["wrist", "thumb_mount", "thumb_base", "thumb_metacarpal", "thumb_flex_mount", "thumb_distal", "thumb_tip"]
        finger = lambda f: ["palm", f"{f}_proximal", f"{f}_intermediate", f"{f}_distal", f"{f}_tip"]
        lines = [thumb, ["wrist", "palm"], finger("middle")] + [finger(f) for f in fingers if f != "middle"]
        names = list(dict.fromkeys(sum(lines, [])))
        qc = hand.q_comfort  # other fingers (not in q) drawn at the middle finger's comfort posture
        fixed = {f"{f}_{j}": float(qc[2 + k]) for f in fingers if f != "middle" for k, j in enumerate(("mcp", "pip"))}
        draw = KinematicChain(DEFAULT_URDF, names, joints=list(JOINTS), q_fixed=fixed)

        def hand_lines(ax, q, axes, color, ls="-", others=True):
            P = draw.transforms(q)[0, :, :3, 3] * 1e3
            for k, line in enumerate(lines if others else lines[:3]):
                p = P[[names.index(n) for n in line]][:, axes]
                ax.plot(p[:, 0], p[:, 1], ls, marker="o", ms=2, lw=2 if k < 3 else 1, color=color if k < 3 else "0.8")

        r = hand.remote
        face = ((r.x[0], r.z[0]), r.x[1] - r.x[0], r.z[1] - r.z[0])  # the remote, face and side view
        side = ((r.z[0], r.face_y), r.z[1] - r.z[0], r.thickness)

        def hand_views(learnt, title):
            # Face and side views: the remote, its buttons, the start posture of rollout 0 and its
            # end under the true and the `learnt` rollout; yields (ax, coordinate pair) to draw on.
            fig, axes = plt.subplots(1, 2, figsize=(10, 4.6), gridspec_kw={"width_ratios": [1, 1.6]})
            for ax, view, (a, b) in ((axes[0], "face", (0, 2)), (axes[1], "side", (2, 1))):
                (x0, y0), w, h = face if view == "face" else side
                ax.add_patch(Rectangle((x0 * 1e3, y0 * 1e3), w * 1e3, h * 1e3, fc="0.93", ec="0.5"))
                for name, c in r.buttons.items():
                    color = "tab:orange" if name == "up" else "tab:blue"
                    ax.plot(c[a] * 1e3, c[b] * 1e3, "s", ms=8, mec="k", color=color, zorder=5)
                hand_lines(ax, roll["true"][0, 0], [a, b], "0.6")
                hand_lines(ax, roll["true"][0, -1], [a, b], "k", others=False)
                hand_lines(ax, roll[learnt][0, -1], [a, b], "tab:red", "--", others=False)
                yield ax, (a, b)
                ax.set(aspect="equal", title=f"{view} view: {title}")
                ax.grid(alpha=0.3)
            axes[0].set(xlabel="x (mm, across the palm)", ylabel="z (mm, along the fingers)", xlim=(-100, 35), ylim=(-5, 235))
            axes[1].set(xlabel="z (mm)", ylabel="y (mm, palm normal)", xlim=(-5, 235), ylim=(100, -8))
            axes[0].legend(fontsize=7, loc="lower left")
            fig.tight_layout()

        for ax, (a, b) in hand_views("learnt", "press ▲ (orange); ▼ blue"):
            for i in range(8):  # thumb-tip paths of 8 rollouts
                for k, c, ls in (("true", "k", "-"), ("learnt", "tab:red", "--")):
                    ax.plot(tips[k][i, :, a] * 1e3, tips[k][i, :, b] * 1e3, ls, color=c, lw=1,
                            label=f"thumb tip, {k}" if i == 0 else None)
        """
    ),
    md(
        """
        Grey: the start posture of rollout 0; black / red dashed: the thumb and middle finger at the
        end under the true / learnt constraint (they coincide), and the thumb-tip paths of 8 rollouts.
        """
    ),
    md(
        r"""
        ## Whole behaviour from data: learn π̃ too

        The rollouts above reuse the *true* null-space policy $\pi = -(q - q^*)$. It can be learnt from
        the same recording (constraint-consistent learning, Howard et al. 2009): `model.fit_policy(X)`
        fits $\tilde\pi(x) = W_\pi^\top\beta(x)$ (16 k-means RBFs) to step 1's $\tilde u_{ns}$ through the
        learnt projection,

        $$\min_{W_\pi}\ \sum_n \lVert \tilde u_{ns,n} - \tilde N_n\,\tilde\pi(x_n)\rVert^2 + \text{ridge},$$

        one linear solve. The data show $\pi$ only through $N = \mathrm{diag}(0, 0, 1, 1)$: its thumb
        part (along the constraint) is never observed, and the ridge keeps $\tilde\pi$ small there.
        **NCPE** $=\lVert N(\pi - \tilde\pi)\rVert^2$ is the error that shows in constrained motion;
        **NUPE** $=\lVert \pi - \tilde\pi\rVert^2$ includes the unobservable thumb part, so it stays large
        (both normalised by the variance of the true $\pi$; the NUPE of $\tilde\pi = N\pi$, exact in the
        null space and zero along the constraint, is printed for reference). Replaying the ▲ press
        with $\tilde\pi$ (`model.policy`) in place of `hand.null_space_policy` uses nothing but what was
        learnt; the middle finger, free in the null space, moves by $\tilde\pi$ alone.
        """
    ),
    code(
        """
        t0 = time.perf_counter()
        model.fit_policy(train.X, policy="rbf", policy_basis=16, centres="kmeans")
        e = tc.evaluate(model, test.X, test.U, N=test.N, pi=test.pi)
        print(f"π̃ fitted in {time.perf_counter() - t0:.2f} s;  NCPE {100 * float(e['NCPE']):.3g}, "
              f"NUPE {100 * float(e['NUPE']):.3g}  (×10⁻²)")
        pi_ns = (test.N @ test.pi.unsqueeze(-1)).squeeze(-1)  # Nπ: exact in the null space, 0 along A
        print(f"for reference, π̃ = Nπ: NCPE 0, NUPE {100 * float(tc.nupe(test.pi, pi_ns)):.3g}  (×10⁻²)")

        pol = control.projected_policy(model, hand.task, target, 2.0, model.policy)
        roll["learnt + π̃"] = control.rollout(q0, pol, 100, hand.dt)
        tips["learnt + π̃"] = hand.chain.position(roll["learnt + π̃"].reshape(-1, 4)).reshape(len(q0), -1, 6)
        def end_gap(k, sl):  # (40,) distances at the end, mm
            return (tips[k][:, -1, sl] - tips["true"][:, -1, sl]).norm(dim=-1) * 1e3

        print("distance to the true-everything rollout at the end (mm), learnt π̃ (with the true π):")
        for part, sl in (("thumb tip", slice(0, 3)), ("middle tip", slice(3, 6))):
            d, d0 = end_gap("learnt + π̃", sl), end_gap("learnt", sl)
            print(f"  {part:10s} median {d.median():.2e} ({d0.median():.2e}), "
                  f"max {d.max():.2e} ({d0.max():.2e})")
        """
    ),
    code(
        """
        for ax, (a, b) in hand_views("learnt + π̃", "press ▲ with π̃ learnt too"):
            for i in range(8):  # thumb- and middle-tip paths of 8 rollouts
                for k, c, ls in (("true", "k", "-"), ("learnt + π̃", "tab:red", "--")):
                    for s in (slice(0, 3), slice(3, 6)):
                        lab = f"tips, {'true A, N, π' if k == 'true' else 'learnt Ñ and π̃'}"
                        p = tips[k][i, :, s] * 1e3
                        ax.plot(p[:, a], p[:, b], ls, color=c, lw=1, label=lab if i + s.start == 0 else None)
        """
    ),
    md(
        """
        Grey: the start posture of rollout 0; black / red dashed: the thumb and middle finger at the
        end with the true $A$, $N$, $\\pi$ / the learnt $\\tilde N$ and $\\tilde\\pi$, and the thumb- and
        middle-tip paths of 8 rollouts.

        Next: [04_your_own_data](04_your_own_data.ipynb) — the same pipeline on a recording of your own.
        """
    ),
]

# ============================================================================ 04 own data
NB04 = [
    md(
        """
        # 4 · Your own data: files, tensorboard, saved models

        A recording is a table of states $x$ and actions $u$ — nothing else is needed. This notebook
        uses a simulated recording as a stand-in for yours:

        write a CSV → `tc.read_recording` → `tc.learn_constraints(..., log_dir=...)` → look at the
        tensorboard logs → `model.save` / `tc.load`.

        Everything is written to `notebooks/runs/` (ignored by git).
        """
    ),
    code(
        SETUP
        + """
import shutil
from pathlib import Path

import numpy as np

from torch_constraints.systems.planar_arm import PlanarArm

WORK = Path("runs")
WORK.mkdir(exist_ok=True)
"""
    ),
    md(
        """
        ## The file formats

        * **CSV**: a header row and columns `x0 … x{P-1}` (state), `u0 … u{Q-1}` (action) and optionally
          `group` (an integer label per row, e.g. the trajectory or demonstration; validation then
          holds out whole groups).
        * **.npz**: arrays `X (N, P)`, `U (N, Q)`, optional `groups (N,)`, and optional ground truth for
          evaluation: `N (N, Q, Q)`, `pi`, `u_ns`, `u_ts (N, Q)`.

        Here: 15 trajectories of the three-link arm with the task space $(x, \\psi)$ as "your" recording
        (no ground truth in the CSV), and a second set with ground truth as an `.npz` test file.
        """
    ),
    code(
        """
        arm = PlanarArm()
        rec = arm.generate("xpsi", n_traj=15, n_steps=50, seed=0)
        tc.io.write_csv(WORK / "data.csv", rec.X, rec.U, groups=rec.traj)

        ref = arm.generate("xpsi", n_traj=15, n_steps=50, seed=1)
        np.savez(WORK / "test.npz", X=ref.X.numpy(), U=ref.U.numpy(), N=ref.N.numpy(),
                 pi=ref.pi.numpy(), u_ns=ref.u_ns.numpy(), u_ts=ref.u_ts.numpy())

        print("".join((WORK / "data.csv").open().readlines()[:3]))
        """
    ),
    md(
        """
        ## Read and learn

        `tc.read_recording` checks the file (columns, shapes, NaN/Inf, integer groups) and raises a
        one-line `ValueError` naming the file and the problem. With `log_dir=`, the call writes a
        tensorboard run folder `log_dir/run_name` (an existing folder of that name gets a `-2`, `-3`, …
        suffix; this notebook removes its previous run first).
        """
    ),
    code(
        """
        data = tc.read_recording(WORK / "data.csv")
        print(f"X {data.X.shape}, U {data.U.shape}, groups {np.unique(data.groups).size}, truth: {list(data.truth)}")

        shutil.rmtree(WORK / "own_data", ignore_errors=True)
        t0 = time.perf_counter()
        model = tc.learn_constraints(data.X, data.U, groups=data.groups, ns_basis=30, constraint_basis=16,
                                     centres="kmeans", log_dir=WORK, run_name="own_data", progress=False)
        print(f"{model} in {time.perf_counter() - t0:.1f} s; run folder: {model.run_dir}")
        """
    ),
    md(
        """
        Without ground truth, the rank curve eq. (10) (`model.eq10`) is what tells you how many task
        dimensions the data show. With a test file that has ground truth, `tc.evaluate` gives the
        errors (eq. 14–16); `log_dir=True` also writes them into the model's run (`eval/…` tags):
        """
    ),
    code(
        """
        print("eq. (10) after 0..3 rows:", model.eq10)
        test = tc.read_recording(WORK / "test.npz")
        errs = tc.evaluate(model, test.X, test.U, **test.truth, log_dir=True)  # N=, pi=, u_ns=, u_ts=
        print(f"rank {int(errs['rank'])}, " + ", ".join(f"{k} {float(v):.3e}" for k, v in errs.items() if k != "rank"))
        """
    ),
    md(
        """
        ## Tensorboard

        From the repository root, in a terminal:

        ```bash
        tensorboard --logdir notebooks/runs
        ```

        and open http://localhost:6006 (inside Jupyter: `%load_ext tensorboard` then
        `%tensorboard --logdir runs`). What a run holds (see `torch_constraints/monitor.py`):
        `step1/eq6/…` (eq. 6 per solver iteration), `rows/…` (each row's objective per iteration),
        `rank/eq10` (eq. 10 after s rows), `rank/chosen`, the hyper-parameters, figures
        (`figures/rank_curve`), and `eval/…` from `tc.evaluate`. The same data, read back here with
        tensorboard's `EventAccumulator`:
        """
    ),
    code(
        """
        from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

        ea = EventAccumulator(model.run_dir, size_guidance={"scalars": 0, "images": 0})
        ea.Reload()
        tags = ea.Tags()
        print(f"{len(tags['scalars'])} scalar tags, e.g.:")
        for t in [t for t in tags["scalars"] if not t.startswith("rows/")] + [t for t in tags["scalars"] if t.startswith("rows/")][:3]:
            print("  ", t)
        print("images:", tags["images"], "(shown below)")
        print("rank/eq10:", [f"{e.value:.3g}" for e in ea.Scalars("rank/eq10")])
        print("rank/chosen:", ea.Scalars("rank/chosen")[0].value, "  eval/NPPE:", f"{ea.Scalars('eval/NPPE')[0].value:.3g}")
        """
    ),
    code(
        """
        from IPython.display import Image

        Image(ea.Images("figures/rank_curve")[0].encoded_image_string, width=320)  # the figure as tensorboard shows it
        """
    ),
    code(
        """
        %matplotlib inline
        # (the line above: tensorboard logging inside learn_constraints switched matplotlib to its
        #  non-interactive Agg backend; this switches the notebook back to inline plots)
        fig, (ax, ax2) = plt.subplots(1, 2, figsize=(9, 3.2))
        ev = ea.Scalars("step1/eq6/restart0")
        ax.semilogy([e.step for e in ev], [e.value for e in ev], ".-")
        ax.set(xlabel="solver iteration", ylabel="eq. (6)", title="step1/eq6/restart0")
        for t in [t for t in tags["scalars"] if t.startswith("rows/") and t.endswith("restart0")][:4]:
            ev = ea.Scalars(t)
            ax2.semilogy([e.step for e in ev], [e.value for e in ev], ".-", label=t, ms=3)
        ax2.set(xlabel="solver iteration", ylabel="row objective", title="rows/…")
        ax2.legend(fontsize=6)
        fig.tight_layout()
        """
    ),
    md(
        """
        ## Save, load, predict

        The model file holds everything needed for predictions (an Algorithm 1 model's `features` are
        code: pass them again to `tc.load(path, features=...)`).
        """
    ),
    code(
        """
        model.save(WORK / "model.pt")
        same = tc.load(WORK / "model.pt")
        print(same, same.config)
        Xq = test.X[:5]
        for name in ("constraint", "projection", "null_space_component"):
            print(name, "identical:", torch.equal(getattr(model, name)(Xq), getattr(same, name)(Xq)))
        print("Ñ at the first test state:\\n", same.projection(Xq)[0])
        """
    ),
    md(
        """
        ## The same from the command line

        The package's command-line tool does these steps on files (not run here). In the simplest form,

        ```bash
        cd notebooks/runs
        torch-constraints fit data.csv --out model.pt --log-dir runs
        torch-constraints evaluate model.pt test.npz
        ```

        and with this notebook's settings `fit data.csv --out model.pt --ns-basis 30 --constraint-basis 16
        --centres kmeans --log-dir . --run-name own_data_cli`. `fit` reads a recording (`.csv` or `.npz`; a
        `group` column / `groups` array is used for validation), learns, and saves the model (and a
        sidecar `model.pt.json`), with a tensorboard run under `--log-dir`; Algorithm 1 takes
        `--features jacobian --urdf FILE --link NAME`. `evaluate` prints the rank, eq. (10) on the file
        and the errors its ground truth allows. See `torch-constraints fit --help`.
        """
    ),
]

NOTEBOOKS = {
    "01_quickstart_toy": NB01,
    "02_three_link_arm": NB02,
    "03_ar10_hand": NB03,
    "04_your_own_data": NB04,
}


def make(cells) -> nbformat.NotebookNode:
    nb = new_notebook(cells=cells)
    for i, cell in enumerate(nb.cells):  # stable ids: rebuilding changes only outputs
        cell.id = f"cell-{i:02d}"
    nb.metadata["kernelspec"] = {
        "name": "python3",
        "display_name": "Python 3 (ipykernel)",
        "language": "python",
    }
    nb.metadata["language_info"] = {"name": "python"}
    return nb


def execute(nb: nbformat.NotebookNode, cwd: Path, timeout: int = 300) -> float:
    """Execute ``nb`` in place (kernel working directory ``cwd``); returns seconds."""
    from nbclient import NotebookClient

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    client = NotebookClient(
        nb,
        timeout=timeout,
        kernel_name="python3",
        resources={"metadata": {"path": str(cwd)}},
        record_timing=False,
    )
    t0 = time.perf_counter()
    client.execute()
    return time.perf_counter() - t0


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("only", nargs="*", help="name prefixes of the notebooks to build (default: all)")
    ap.add_argument("--no-execute", action="store_true", help="write the notebooks without outputs")
    args = ap.parse_args(argv)
    for name, cells in NOTEBOOKS.items():
        if args.only and not any(name.startswith(p) for p in args.only):
            continue
        nb = make(cells)
        path = HERE / f"{name}.ipynb"
        if not args.no_execute:
            secs = execute(nb, HERE)
            print(f"{name}: executed in {secs:.1f} s", flush=True)
        nbformat.validate(nb)
        nbformat.write(nb, path)
        print(f"wrote {path.relative_to(HERE.parent)} ({path.stat().st_size / 1024:.0f} KiB)", flush=True)


if __name__ == "__main__":
    sys.exit(main())
