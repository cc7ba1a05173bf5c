# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#       format_version: '1.3'
#       jupytext_version: 1.19.8
#   kernelspec:
#     display_name: Python 3 (ipykernel)
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 2 · The planar three-link arm (§IV-B, Table II, Fig. 5)
#
# State $x = q \in \mathbb{R}^3$ (joint angles), action $u = \dot q$. The task coordinates of the
# end effector are $r = (x, z, \psi)$ with Jacobian $J(q)$ (3 × 3). A task controls two of them,
# chosen by a selection $\Lambda$, so the constraint is $A(q) = \Lambda J(q)$ (2 × 3), the task
# policy is $b = K(r^*_{sel} - r_{sel})$ and the null-space policy $\pi = -q$ (comfort posture 0).
#
# This notebook: URDF → forward kinematics and Jacobian → data for the task space $(x, z)$ →
# **learn a** (Algorithm 2: rows of $\tilde A$ as RBF functions of the state) and **learn λ**
# (Algorithm 1: a selection $\tilde\Lambda$ of the Jacobian rows $x, z, \psi$) → NPPE → a new task
# in the learnt task space: reach the unseen target $r' = (-1, 2)$.
#
# **Smaller than the paper, to run in well under a minute:** 20 + 20 trajectories × 50 steps
# (paper: 50 + 50), step 1 with 40 k-means RBFs (paper: 100), rows with 16 RBFs (paper: 50 for
# learn a), one trial. The paper-size results are in
# [`experiments/results/table2.md`](../experiments/results/table2.md) and
# [`fig5.md`](../experiments/results/fig5.md).

# %%
import math
import time

import matplotlib.pyplot as plt
import torch

import torch_constraints as tc

# %config InlineBackend.figure_formats = ["png"]
plt.rcParams.update({"figure.dpi": 72, "font.size": 9})
torch.set_printoptions(precision=4)

from pathlib import Path

from torch_constraints import control
from torch_constraints.kinematics import KinematicChain
from torch_constraints.systems.planar_arm import PlanarArm, selection_rows

# %% [markdown]
# ## Kinematics from the URDF
#
# `KinematicChain` parses the URDF (`yourdfpy`) and evaluates batched forward kinematics and
# geometric Jacobians with `pytorch-kinematics`. For a planar arm, `planar_task` gives
# $r = (x, z, \psi)$ and its 3 × 3 Jacobian. A finite-difference check:

# %%
URDF = Path("../urdf/planar_3link.urdf")  # links 1, 1, 0.5; joints about -y
chain = KinematicChain(URDF, "end_effector")
print("joints:", chain.joint_names)

q = torch.tensor([[0.1, 1.6, 0.1], [0.5, -0.3, 1.0]], dtype=torch.float64)  # a batch of 2 states
r, J = chain.planar_task(q)
print("r = (x, z, ψ):\n", r)
print("J at q[0]:\n", J[0])

h = 1e-6
J_fd = torch.stack(
    [
        (chain.planar_task(q + h * e)[0] - chain.planar_task(q - h * e)[0]) / (2 * h)
        for e in torch.eye(3, dtype=torch.float64)
    ],
    dim=-1,
)
print(f"max |J - finite differences| = {(J - J_fd).abs().max():.1e}")

# %% [markdown]
# ## Data
#
# `PlanarArm` simulates the operational-space controller on that URDF (explicit Euler,
# Δt = 0.05): each trajectory starts near $q = (5°, 95°, 5°)$ and moves towards its own random
# target of the selected coordinates $(x, z)$, while $\pi$ pulls the posture towards 0 in the null
# space. Every sample satisfies $u = A^+b + N\pi$ and $Au = b$:

# %%
arm = PlanarArm(URDF)
train = arm.generate("xz", n_traj=20, n_steps=50, seed=0)
test = arm.generate("xz", n_traj=20, n_steps=50, seed=1)
print(f"train X {tuple(train.X.shape)}, U {tuple(train.U.shape)}, {int(train.traj.max()) + 1} trajectories")
print(f"max |u - (A⁺b + Nπ)| = {(train.U - train.u_ts - train.u_ns).abs().max():.1e}")
print(f"max |A u - b|        = {(train.A @ train.U.unsqueeze(-1) - train.b.unsqueeze(-1)).abs().max():.1e}")


# %% [markdown]
# ## Learn a (Algorithm 2) and learn λ (Algorithm 1)
#
# Step 1 (eq. 6) is the same for both: it is fitted once, by the first call, and its $\tilde u_{ns}$
# at the training points is passed to the second (`null_space_component=`). `groups=train.traj`
# makes every validation split hold out whole trajectories (neighbouring samples of one
# trajectory look alike). For learn λ, `features` gives the candidate rows $\Phi(q)$: here the
# task Jacobian, rows $x, z, \psi$, and the learnt constraint is $\tilde A = \tilde\Lambda\,\Phi$.


# %%
def phi(X):  # candidate rows: the task Jacobian (N, 3, 3), rows x, z, ψ
    return arm.task(X)[1]


t0 = time.perf_counter()
model_a = tc.learn_constraints(
    train.X, train.U, ns_basis=40, constraint_basis=16, centres="kmeans", groups=train.traj
)
t1 = time.perf_counter()
model_l = tc.learn_constraints(
    train.X,
    train.U,
    features=phi,
    constraint_basis=16,
    centres="kmeans",
    groups=train.traj,
    null_space_component=model_a.null_space_component(train.X),
)
t2 = time.perf_counter()
print(f"learn a: {model_a} ({t1 - t0:.1f} s, steps 1-3)")
print(f"learn λ: {model_l} ({t2 - t1:.1f} s, steps 2-3)")

# %% [markdown]
# The learnt selection $\tilde\Lambda$ (2 × 3, orthonormal rows) should span the $x$ and $z$
# coordinates and give no weight to $\psi$ — any rotation of the two true rows is as good:

# %%
Lam = model_l.selection(test.X[:1])[0]
print("Λ̃ =\n", Lam)
print(f"weight on ψ (norm of the third column): {Lam[:, 2].norm():.1e}")

# %% [markdown]
# ## NPPE (eq. 14) on the test trajectories
#
# NNCE is the error of step 1 (shared); the learn λ model has no step-1 model of its own, so
# `tc.evaluate` gives no NNCE for it. For comparison, the paper's Table II for $(x, z)$ (×10⁻²,
# mean ± s.d. over 50 trials): NPPE 3.54 ± 2.29 for learn a, 0.30 ± 0.44 for learn λ; this
# library's results at paper settings are in [`table2.md`](../experiments/results/table2.md).

# %%
for name, m in (("learn a", model_a), ("learn λ", model_l)):
    e = tc.evaluate(m, test.X, test.U, N=test.N, pi=test.pi, u_ns=test.u_ns)
    print(
        f"{name}: rank {int(e['rank'])}, "
        + ", ".join(f"{k} {100 * float(v):.3g}" for k, v in e.items() if k != "rank")
        + "  (×10⁻²)"
    )

# %% [markdown]
# ## A new task in the learnt task space (Fig. 5)
#
# The use of a learnt constraint: run a **new** task policy $b' = K(r' - r)$ in the same task space.
# From the start of training trajectory 0, roll out 50 steps towards the training-type target
# $r^* = (1, 0)$ and towards the unseen $r' = (-1, 2)$ (`nan`: ψ is not controlled), under
#
# * the true constraint: $u = A^+ b' + N\pi$ with $A = \Lambda J$, $b' = \Lambda K (r' - r)$;
# * learn λ, **form (a)**: the same law with $\tilde\Lambda$ — $u = \tilde A^+\tilde\Lambda K(r' - r) +
#   \tilde N\pi$, $\tilde A = \tilde\Lambda J$ (`control.selection_policy`);
# * learn a, **form (b)**: its rows have no task coordinates, so a controller acts through the
#   full Jacobian and the learnt projection keeps the task part,
#   $u = (I - \tilde N) J^+ K(r' - r) + \tilde N \pi$ (`control.projected_policy`).

# %%
nan = math.nan
targets = torch.tensor([[1.0, 0.0, nan], [-1.0, 2.0, nan]], dtype=torch.float64)  # r*, r′
start = train.q_traj[0, 0].expand(2, 3)
policies = {
    "true": control.selection_policy(
        selection_rows("xz"), arm.task, targets, arm.gain, arm.null_space_policy
    ),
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

# %%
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
    ax.set(
        aspect="equal",
        xlim=(-2.1, 2.1),
        ylim=(-1.3, 2.6),
        xlabel="x",
        ylabel="z",
        title=("training-type target r* = (1, 0)" if j == 0 else "unseen target r′ = (−1, 2)"),
    )
    ax.grid(alpha=0.3)
axes[0].legend(fontsize=7, loc="lower left")
fig.tight_layout()

# %% [markdown]
# **What this shows.** Both models have the right rank and follow the true rollout to the
# training-type target. Towards the unseen $r'$, the learn λ rollout stays on top of the true
# one, while the learn a rollout goes elsewhere and stops short of $r'$. The new task needs the
# constraint in postures the demonstrations never visited (below: the true $r'$ rollout ends far
# from every training state, compared with the spacing of the training states). Learn λ only
# has to find a selection of Jacobian rows, and $J(q)$ is known everywhere; learn a's rows are
# RBF functions of the state, fitted where the data are, and they extrapolate there. How much
# learn a misses depends on the data and settings: at paper settings
# ([`fig5.md`](../experiments/results/fig5.md)) the single learn a model ends 0.56 from the true
# rollout at $r'$ (2 % of the reach is 0.05), a six-seed ensemble of it (below) 0.011, and learn λ
# stays within 0.006 for every task space.

# %%
for k in ("true", "learn a", "learn λ"):
    # joint-space distance to the nearest training state
    dist = torch.cdist(traj[k][1], train.X).min(dim=1).values
    print(
        f"{k:8s} r′ rollout: final state {dist[-1]:.3f} rad from the nearest training state "
        f"(max {dist.max():.3f})"
    )
gap = torch.cdist(train.X, train.X).fill_diagonal_(float("inf")).min(dim=1).values.median()
print(f"(median distance between neighbouring training states: {gap:.3f} rad)")

# %% [markdown]
# ## Learn a as a seed ensemble
#
# Off the training states a single learn a fit is one draw from a wide distribution: the same
# data with another `seed` (k-means centres, restarts, validation split) gives rows that
# agree on the data and turn differently away from it. `tc.learn_ensemble` learns the model
# with several seeds; the `tc.ConstraintEnsemble` it returns predicts with the projector
# nearest the mean of the members' $\tilde N_k(x)$, and `control` replays through it like
# through a model. `ensemble.spread(q)` is the members' disagreement (about the sine of the
# angle between their null directions): large where the data say little.

# %%
ens = tc.learn_ensemble(
    train.X, train.U, members=4, ns_basis=40, constraint_basis=16, centres="kmeans", groups=train.traj
)
print(ens)
runs = {f"seed {s}": m for s, m in enumerate(ens.members)} | {"ensemble": ens}
print("end-effector distance to the true rollout at the end (r*, r′):")
for k, m in runs.items():
    pol = control.projected_policy(m, arm.task, targets, arm.gain, arm.null_space_policy)
    d = (joints_xz(control.rollout(start, pol, 50, arm.dt))[..., -1, :] - pts["true"][..., -1, :]).norm(
        dim=-1
    )
    print(f"  {k:9s} {d[0, -1]:.4f}  {d[1, -1]:.4f}")
print(
    f"spread on the training states: median {ens.spread(train.X).median():.3f}; "
    f"on the true r′ path: max {ens.spread(traj['true'][1]).max():.3f}"
)

# %% [markdown]
# Here seed 0 — the learn a model above — misses $r'$ by far more than 2 % of the reach, the
# other seeds do not, and the ensemble ends closest of all; its members agree on the training
# states and part ways along the $r'$ path. Which seed misses is chance: on Fig. 5's data and
# settings single fits end within 2 % of the reach at $r'$ in about half of the trials, six-seed
# ensembles in all six measured ([`fig5_ensemble.md`](../experiments/results/fig5_ensemble.md)).

# %% [markdown]
# ## Whole behaviour from data: learn π̃ too
#
# The rollouts above reuse the *true* null-space policy $\pi = -q$, as the paper does. With the
# learnt $\tilde N$ and step 1's $\tilde u_{ns}$, $\pi$ can be learnt from the same recording
# (constraint-consistent learning, Howard et al. 2009): `model.fit_policy(X)` fits
# $\tilde\pi(x) = W_\pi^\top\beta(x)$ (16 k-means RBFs) by
#
# $$\min_{W_\pi}\ \sum_n \lVert \tilde u_{ns,n} - \tilde N_n\,\tilde\pi(x_n)\rVert^2 + \text{ridge},$$
#
# one linear solve. The data show $\pi$ only through $N$: its part along the constraint (in the
# row space of $A$) is never observed, and the ridge keeps it small. Hence two errors
# (`tc.evaluate` with `N=`, `pi=`; ×10⁻², normalised by the variance of the true $\pi$):
# **NCPE** $=\lVert N(\pi - \tilde\pi)\rVert^2$, the error that shows in constrained motion, and
# **NUPE** $=\lVert \pi - \tilde\pi\rVert^2$, which includes the unobservable part and so stays large
# (here $\pi = -q$ varies little about a large mean, so even $\tilde\pi = N\pi$, exact in the null
# space and zero along the constraint, has a NUPE far above 1; it is printed for reference).
# The learn λ model has no step-1 model of its own: it gets learn a's $\tilde u_{ns}$. Then the
# rollouts use nothing but what was learnt: $\tilde A$ (or $\tilde N$) *and* $\tilde\pi$
# (`model.policy`, a callable $x \mapsto \tilde\pi$, in place of `arm.null_space_policy`).

# %%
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

# %%
fig, axes = plt.subplots(1, 2, figsize=(10, 4.2))
p0 = pts["true"][1, 0]
for ax, k in zip(axes, policies_pi, strict=True):
    ax.plot(p0[:, 0], p0[:, 1], "-o", color="0.7", lw=4, ms=4, label="start")
    curves = (
        ("true A, N, π (final)", pts["true"], "k", "-"),
        (f"{k}, true π", pts[k], "tab:blue", ":"),
        (f"{k} + π̃ (all learnt)", pts_pi[k], "tab:red", "--"),
    )
    for lab, P, c, ls in curves:
        ax.plot(P[1, :, -1, 0], P[1, :, -1, 1], ls, color=c, lw=1.5)
        ax.plot(P[1, -1, :, 0], P[1, -1, :, 1], ls, marker="o", color=c, lw=2, ms=3, label=lab)
    ax.plot(targets[1, 0], targets[1, 1], "*", color="tab:green", ms=14, label="target r′")
    ax.set(
        aspect="equal",
        xlim=(-2.1, 2.1),
        ylim=(-1.3, 2.6),
        xlabel="x",
        ylabel="z",
        title=f"unseen target r′ = (−1, 2): {k} + π̃",
    )
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower left")
fig.tight_layout()

# %% [markdown]
# Next: [03_ar10_hand](03_ar10_hand.ipynb) — a hand whose constraint has fewer independent rows
# than it seems.
