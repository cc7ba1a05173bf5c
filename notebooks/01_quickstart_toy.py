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
# # 1 · Quick start: the 2-D toy system (§IV-A, Table I)
#
# Observations follow the operational-space law
#
# $$u = A(x)^+ b(x) + N(x)\,\pi(x), \qquad N = I - A^+A .$$
#
# In the toy system of the paper the state $x \in [-1, 1]^2$ and the action $u \in \mathbb{R}^2$;
# the constraint is one unit row $A = a^\top = (\cos\theta, \sin\theta)$, the task policy is
# $b = 0.1\,(r^* - a^\top x)$ with a random $r^*$ per point, and the null-space policy $\pi$ is a
# limit cycle. Only $(x, u)$ is given to the learner; $A$, $b$, $N$ and $\pi$ are unknown.
#
# This notebook: generate 150 points → learn (steps 1–3) → check the rank and the errors of
# eq. (14)–(16) → plot → 50 trials in one batched call → save and load.

# %%
import math
import time

import matplotlib.pyplot as plt
import torch

import torch_constraints as tc

# %config InlineBackend.figure_formats = ["png"]
plt.rcParams.update({"figure.dpi": 72, "font.size": 9})
torch.set_printoptions(precision=4)

from torch_constraints.systems import toy

# %% [markdown]
# ## Data
#
# `toy.generate` returns batched data `(trials, N, ·)` with the ground truth of every point
# (`A`, `N`, `pi`, `u_ns`, `u_ts`, `b`); `[0]` takes the first (only) trial. The test set uses
# the same constraint angle θ but new states.

# %%
train = toy.generate("limit_cycle", n_points=150, seed=0)[0]
test = toy.generate("limit_cycle", n_points=150, seed=1, theta=train.theta)[0]
print(f"X {tuple(train.X.shape)}, U {tuple(train.U.shape)}, dtype {train.X.dtype}")
print(f"true constraint angle θ = {math.degrees(train.theta):.2f}°, a = {train.A[0, 0].tolist()}")

# %% [markdown]
# ## Learn
#
# One call runs the three steps of the paper:
#
# 1. **eq. (6)**: the null-space component $\tilde u_{ns}(x) = W^\top\beta(x)$ (16 normalised
#    Gaussian RBFs on a 4 × 4 grid, `ns_basis=16`);
# 2. **Algorithm 2**: rows of $\tilde A$, one at a time, as unit vectors from spherical angles
#    (eq. 13) fitted by eq. (8);
# 3. **eq. (10)**: a row is kept only while eq. (10) falls — this gives the rank.
#
# Inputs may be tensors or numpy arrays; the computation is float64 and fully seeded (`seed=0`).

# %%
t0 = time.perf_counter()
model = tc.learn_constraints(train.X, train.U)
print(f"{model} in {time.perf_counter() - t0:.2f} s")
print("rank:", model.rank)

# %% [markdown]
# ## Errors (eq. 14–16)
#
# With ground truth, `tc.evaluate` returns the rank and the normalised errors the truth allows:
# **NPPE** (eq. 14, needs the true `N` and `pi`), **NPOE** (eq. 15) and **NNCE** (eq. 16, needs the
# true `u_ns`). Each is a mean over the points divided by $\sigma_u^2$, the total variance of the
# observed `U`. The paper's Table I reports them ×10⁻².

# %%
errs = tc.evaluate(model, test.X, test.U, N=test.N, pi=test.pi, u_ns=test.u_ns)
for k, v in errs.items():
    print(f"{k:5s} {float(v):.3e}")

# %% [markdown]
# The same NPPE by hand — with the metric function `tc.nppe`, and from its definition
# $\mathrm{NPPE} = \frac{1}{N\sigma_u^2}\sum_{n=1}^{N} \lVert N_n\pi_n - \tilde N_n\pi_n\rVert^2$ over the
# $N$ test points, where $N_n$ is the true projection at point $n$ and
# $\tilde N = I - \tilde A^+\tilde A$ (eq. 3) is `model.projection`:

# %%
N_learnt = model.projection(test.X)  # (150, 2, 2), eq. (3)
nppe_fn = tc.nppe(test.N, N_learnt, test.pi, test.U)
sigma2 = (test.U - test.U.mean(0)).square().sum(-1).mean()  # total variance of U
err = (test.N - N_learnt) @ test.pi.unsqueeze(-1)
nppe_manual = err.square().sum((-2, -1)).mean() / sigma2
print(f"tc.evaluate {float(errs['NPPE']):.6e}")
print(f"tc.nppe     {float(nppe_fn):.6e}")
print(f"by hand     {float(nppe_manual):.6e}")

# %% [markdown]
# ## Learnt vs true
#
# A row of $A$ is defined only up to its sign (and the rows of a rank-$S$ constraint only up to a
# rotation among themselves): compare directions, or compare projections $N$.

# %%
a_true = test.A[0, 0]
a_learnt = model.constraint(test.X)[0, 0]  # constant here: the row model chose constant rows
angle = math.degrees(math.acos(min(1.0, abs(float(a_true @ a_learnt)))))
print(f"true a   {a_true.tolist()}\nlearnt a {a_learnt.tolist()}\nangle between them: {angle:.2e}°")

# %%
n = 80  # a subset of the test points, for legibility
X, U, u_true, u_ns = test.X[:n], test.U[:n], test.u_ns[:n], model.null_space_component(test.X[:n])
fig, (ax, ax2) = plt.subplots(1, 2, figsize=(9, 4), gridspec_kw={"width_ratios": [1.2, 1]})
kw = dict(angles="xy", scale_units="xy", scale=4)
ax.quiver(X[:, 0], X[:, 1], U[:, 0], U[:, 1], color="0.7", width=0.004, label="observed u", **kw)
ax.quiver(X[:, 0], X[:, 1], u_true[:, 0], u_true[:, 1], color="k", width=0.007, label="true $u_{ns}$", **kw)
ax.quiver(
    X[:, 0],
    X[:, 1],
    u_ns[:, 0],
    u_ns[:, 1],
    color="tab:red",
    width=0.0025,
    label="learnt $\\tilde u_{ns}$",
    **kw,
)
for v, c, lab in ((a_true, "k", "true a"), (a_learnt, "tab:red", "learnt row of $\\tilde A$")):
    ax.plot(
        [-1.3 * v[0], 1.3 * v[0]], [-1.3 * v[1], 1.3 * v[1]], c, lw=2, ls="--" if c == "k" else ":", label=lab
    )
ax.set(
    aspect="equal",
    xlim=(-1.3, 1.3),
    ylim=(-1.3, 1.3),
    xlabel="$x_1$",
    ylabel="$x_2$",
    title="test points: $u$, $u_{ns}$ and the constraint direction",
)
ax.legend(fontsize=7, loc="lower left")

e10 = model.eq10  # eq. (10) after 0, 1, 2 rows (training data, normalised units)
rows = torch.arange(len(e10))
ax2.semilogy(rows, e10, "o-")
ax2.semilogy([model.rank], [e10[model.rank]], "s", ms=14, mfc="none", color="tab:red", label="kept rank")
ax2.set(
    xticks=rows.tolist(), xlabel="rows s of $\\tilde A$", ylabel="eq. (10)", title="rank selection (§III-C)"
)
ax2.legend()
fig.tight_layout()
print("eq. (10) after 0, 1, 2 rows:", e10)

# %% [markdown]
# The right panel is step 3: eq. (10) drops by orders of magnitude with the first row and rises
# with a second one (a second row would also remove the null-space motion), so the rank is 1.
#
# ## 50 trials in one call
#
# A 3-D input `(B, N, P)` is `B` independent problems, solved together by one batched
# Levenberg–Marquardt run (each problem with its own damping and stopping). This is the
# limit-cycle row of Table I: 50 trials, each with its own random θ.

# %%
batch = toy.generate("limit_cycle", n_points=150, trials=50, seed=2)
batch_test = toy.generate("limit_cycle", n_points=150, trials=50, seed=3, theta=batch.theta)
t0 = time.perf_counter()
models = tc.learn_constraints(batch.X, batch.U)
print(f"{len(models)} problems in {time.perf_counter() - t0:.1f} s")
print("ranks:", models.ranks.tolist())
print("correct rank (1):", f"{(models.ranks == 1).double().mean():.0%}")

# %%
e = tc.evaluate(models, batch_test.X, batch_test.U, N=batch_test.N, pi=batch_test.pi, u_ns=batch_test.u_ns)
paper = {"NNCE": "0.08 ± 0.02", "NPPE": "0.001 ± 0.002", "NPOE": "0.001 ± 0.002"}  # Table I, ×10⁻²
print("test errors ×10⁻², mean ± s.d. (median) over 50 trials;  paper")
for k in ("NNCE", "NPPE", "NPOE"):
    v = e[k] * 100
    print(f"{k}: {v.mean():.2e} ± {v.std():.2e} ({v.median():.2e});  {paper[k]}")
one = models[3]  # problem 3 alone: an ordinary single-problem model
print(one, "angle θ of trial 3:", f"{math.degrees(batch.theta[3]):.1f}°")

# %% [markdown]
# ## A constant constraint in closed form
#
# The toy's constraint does not depend on the state. `state_dependent=False` (the same as
# `constraint_basis=1`) learns constant rows, and then Algorithm 2 needs no iterations: eq. (10)
# becomes a trace, and the rank-$S$ row space that minimises it is spanned by the $S$ bottom
# eigenvectors of $\sum_n (\tilde u_{ns,n}\tilde u_{ns,n}^\top - \tilde u_{ts,n}\tilde u_{ts,n}^\top)$
# with $\tilde u_{ts} = u - \tilde u_{ns}$: one eigendecomposition per problem. Below, both row
# learners on the same step-1 $\tilde u_{ns}$ of the 50 trials (`null_space_component=`, so only
# the rows and the rank are timed). The default search settles on constant rows here as well, so
# the two agree; the closed form skips the iterations:

# %%
U_ns = models.null_space_component(batch.X)  # step 1 of the 50 trials, (50, 150, 2)
for name, kw in (("default row search", {}), ("state_dependent=False", {"state_dependent": False})):
    t0 = time.perf_counter()
    m = tc.learn_constraints(batch.X, batch.U, null_space_component=U_ns, **kw)
    secs = time.perf_counter() - t0
    v = tc.evaluate(m, batch_test.X, batch_test.U, N=batch_test.N, pi=batch_test.pi)["NPPE"] * 100
    print(
        f"{name:22s} rows in {secs:.3f} s, rank 1: {(m.ranks == 1).double().mean():.0%}, "
        f"NPPE ×10⁻² {v.mean():.2e} ± {v.std():.2e} ({v.median():.2e})"
    )

# %% [markdown]
# ## The sinusoidal policy: the closed form (the default) and the paper's steps
#
# Table I's hardest policy is the sinusoid: with 16 RBFs, eq. (6) learns $\tilde u_{ns}$ with a
# small *rotation* of the whole field (eq. 6 barely penalises it), and Algorithm 2's row
# follows. The default `method="joint"` first fits a constant constraint jointly with
# $\tilde u_{ns}$ in closed form: for a constant projector eq. (10)
# $= \sum_n \lVert \tilde N u_n - \tilde u_{ns,n}\rVert^2$, whose minimum over
# $\tilde u_{ns} = W^\top\beta$ is a least-squares fit; the null space is where the state
# predicts $u$ (held-out residuals, the *predictability spectrum*). Where that explains the
# data it replaces constant rows. `method="paper"` runs Algorithm 2 as written;
# `refine="eq10"` (an option of the paper's method) refits its constant constraints at the
# rank step 3 chose.

# %%
sin = toy.generate("sinusoidal", n_points=150, trials=50, seed=2)
sin_test = toy.generate("sinusoidal", n_points=150, trials=50, seed=3, theta=sin.theta)
for label, kw in (
    ("default (joint)", {}),
    ("method='paper'", {"method": "paper"}),
    ("paper + refine", {"method": "paper", "refine": "eq10"}),
):
    t0 = time.perf_counter()
    m = tc.learn_constraints(sin.X, sin.U, **kw)
    secs = time.perf_counter() - t0
    v = tc.evaluate(m, sin_test.X, sin_test.U, N=sin_test.N, pi=sin_test.pi)["NPPE"] * 100
    print(
        f"{label:16s} {secs:.1f} s, rank 1: {(m.ranks == 1).double().mean():.0%}, "
        f"NPPE ×10⁻² median {v.median():.3g} (mean {v.mean():.3g}; paper 0.011 ± 0.017)"
    )
    if "refine" in kw:
        print("refitted problems:", int(m.train_info.refined.sum()), "of", len(m))
    elif not kw:
        print("made by the closed form:", int(m.train_info.closed_form.sum()), "of", len(m))

# %% [markdown]
# ## Save and load
#
# `model.save` writes the model atomically; `tc.load` reads it back without running code from
# the file (`torch.load(weights_only=True)`). Predictions of the loaded model are identical.

# %%
import tempfile
from pathlib import Path

with tempfile.TemporaryDirectory() as tmp:
    path = Path(tmp) / "toy_model.pt"
    model.save(path)
    same = tc.load(path)
    print(same, same.config)
    for name in ("projection", "constraint", "null_space_component"):
        print(name, "identical:", torch.equal(getattr(same, name)(test.X), getattr(model, name)(test.X)))

# %% [markdown]
# Next: [02_three_link_arm](02_three_link_arm.ipynb) — a robot arm from its URDF, and using the
# learnt constraint with a new task.
