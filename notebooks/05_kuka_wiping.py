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
# # 5 · A 7-joint arm from someone else's URDF: the KUKA iiwa wiping a tilted surface
#
# The paper's robots have at most four joints and a one-dimensional null space. This notebook
# takes a description file the project did not write, the KUKA LBR iiwa shipped inside the
# `pybullet` package (`pip install -e ".[robots]"`), and a task with a **4-D null space**:
# keep the tool on a tilted plane and pointing into it (rank 3) while a circular wiping motion
# runs in the null space.
#
# This notebook: load the robot and check its Jacobian → the wiping data satisfy
# $u = A^+b + N\pi$ with rank $A = 3$ → learn with Algorithm 1 (the tool's Jacobian rows as
# candidates) and Algorithm 2 → the library's answer, and why these data do not decide the rank
# → the replay of an unseen wiping circle through the learnt constraint.
# One trial (12 + 12 demonstrations × 40 steps); the 10-trial experiment is
# [`experiments/results/wiping.md`](../experiments/results/wiping.md).

# %%
import time
import warnings

import matplotlib.pyplot as plt
import torch

import torch_constraints as tc

# %config InlineBackend.figure_formats = ["png"]
plt.rcParams.update({"figure.dpi": 72, "font.size": 9})
torch.set_printoptions(precision=4)

from torch_constraints import control
from torch_constraints.systems import robots
from torch_constraints.systems.wiping import WipingArm

# %% [markdown]
# ## The robot: FK and Jacobians through the library's URDF path
#
# `robots.chain(name)` reads the file from the installed `pybullet_data` (meshes, inertials and
# all) with yourdfpy and pytorch-kinematics and gives batched forward kinematics and geometric
# Jacobians $[v; \omega]$ of the tool link. A central finite difference checks the Jacobian, for
# the iiwa and for the Franka Panda.


# %%
def fd_jacobian(chain, q, h=1e-6):
    """Central differences of the tool position (rows v) at ``q (7,)``: ``(3, 7)``."""
    step = h * torch.eye(q.numel(), dtype=q.dtype)
    p = chain.transforms(torch.cat([q + step, q - step]))[:, 0, :3, 3]  # one batched FK call
    plus, minus = p.chunk(2)
    return ((plus - minus) / (2 * h)).T


for name in ("kuka_iiwa", "franka_panda"):
    chain = robots.chain(name)
    q = 0.3 * torch.randn(7, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    T, J = chain.transforms_and_jacobian(q[None])
    err = (J[0, :3] - fd_jacobian(chain, q)).abs().max()
    print(
        f"{name:13s} {robots.urdf_file(name).name}: tool at {T[0, 0, :3, 3].numpy().round(3)}, "
        f"|J_v - finite differences| = {float(err):.1e}"
    )

# %% [markdown]
# ## The task: stay on the plane, keep the tool along its normal
#
# Per trial a plane with normal $n$ (roll and pitch within ±30°) and in-plane axes $e_1, e_2$;
# the constraint is $A(q) = W J(q)$ with $W = [[n^T, 0], [0, e_1^T], [0, e_2^T]]$: no tool
# velocity across the surface and no rotation about the in-plane axes. The task policy $b$
# holds the tool at a small stand-off with a gain drawn per demonstration; $\pi$ is a circular
# wiping motion about the trial's centre mapped to the joints, plus joint centring.

# %%
arm = WipingArm()
t0 = time.time()
train = arm.generate(seed=0)  # 12 demonstrations of 40 steps
test = arm.generate(seed=100, plane=train.planes[0])
print(f"{len(train)} training and {len(test)} test points ({time.time() - t0:.1f} s)")

Apinv = torch.linalg.pinv(train.A)
recon = (Apinv @ train.b[..., None])[..., 0] + (train.N @ train.pi[..., None])[..., 0]
print("max |u - (A+ b + N pi)|:", f"{float((train.U - recon).abs().max()):.1e}")
print(
    "rank of A at every state:",
    torch.linalg.matrix_rank(train.A).unique().tolist(),
    "-> null space of dimension",
    7 - 3,
)

task_share = float(train.u_ts.square().sum() / train.U.square().sum())
print(f"task motion: {100 * task_share:.1f} % of sum ||u||^2")

# %%
fig = plt.figure(figsize=(8, 3.2))
ax = fig.add_subplot(1, 2, 1, projection="3d")
for k in range(12):
    p = train.tool[train.traj == k]
    ax.plot(*p.T.numpy(), lw=1)
plane = train.planes[0]
s = torch.linspace(-0.12, 0.12, 2, dtype=torch.float64)
g1, g2 = torch.meshgrid(s, s, indexing="ij")
P = plane.point + g1[..., None] * plane.e1 + g2[..., None] * plane.e2
ax.plot_surface(*P.permute(2, 0, 1).numpy(), alpha=0.2, color="grey")
ax.set_title("tool paths of the 12 demonstrations")
ax2 = fig.add_subplot(1, 2, 2)
bnorm = train.b.norm(dim=-1).view(12, 40)
ax2.semilogy(bnorm.T.numpy(), lw=0.8)
ax2.set_xlabel("step")
ax2.set_ylabel("|b|")
ax2.set_title("the task motion decays along each demonstration")
plt.tight_layout()
plt.show()

# %% [markdown]
# ## Learning: Algorithm 1 with the tool's Jacobian rows, and Algorithm 2
#
# `tc.JacobianRows(urdf, link)` gives the candidate rows $\Phi(q)$ (6 × 7) for `features=`,
# and is stored in the model file. `groups=` holds out whole demonstrations in every
# validation split. Everything else is the library's default.

# %%
features = tc.JacobianRows(robots.urdf_file("kuka_iiwa"), "lbr_iiwa_link_7")
models = {}
for label, kw in (("Algorithm 1", dict(features=features)), ("Algorithm 2", {})):
    t0 = time.time()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        models[label] = tc.learn_constraints(train.X, train.U, groups=train.traj, **kw)
    m = models[label]
    e = tc.nppe(test.N, m.projection(test.X), test.pi, test.U)
    flagged = [
        str(w.message).splitlines()[0] for w in caught if isinstance(w.message, tc.AmbiguousRankWarning)
    ]
    print(f"{label}: rank {m.rank} (true 3), test NPPE {float(e):.3g}, {time.time() - t0:.0f} s")
    print("   warning:", flagged[0] if flagged else "none")

# %% [markdown]
# ## Why the data do not decide it
#
# The method reads the task space from what the state does *not* predict: $u_{ns} = N\pi$ is a
# function of $q$, the task motion varies from demonstration to demonstration. Here the task
# motion is about one per cent of $\sum\|u\|^2$ and decays along each demonstration, while
# twelve demonstrations in a 7-D joint space are too few for a regression to predict the
# null-space motion of a held-out demonstration to that accuracy. With the true null-space
# component handed in (`null_space_component=`), the rest of the method finds the constraint:
# the gap is in step 1, the estimate of $u_{ns}$ from these data.

# %%
t0 = time.time()
given = tc.learn_constraints(
    train.X, train.U, features=features, groups=train.traj, null_space_component=train.u_ns
)
e = tc.nppe(test.N, given.projection(test.X), test.pi, test.U)
print(f"Algorithm 1 on the true u_ns: rank {given.rank}, test NPPE {float(e):.2e} ({time.time() - t0:.0f} s)")

# %% [markdown]
# ## Replaying an unseen wiping circle
#
# A learnt constraint is for running *new* tasks (the paper's §IV-B): here the surface moved
# 1 cm along its normal and a circle the demonstrations did not show. `WipingArm.task_fn`
# gives the task for `torch_constraints.control` (a tool-twist error whose target is 0);
# form (a), `selection_policy`, runs $b'$ in the learnt selection's coordinates,
# $u = \tilde A^+ b' + \tilde N \pi'$, and with the true $W$ it is the true controller.

# %%
moved = train.planes[0].moved(0.01, (0.02, -0.01), 0.07)
home = arm.home(moved)
task, pi_new = arm.task_fn(moved), arm.null_policy_fn(moved, home)
zero = torch.zeros(6, dtype=torch.float64)
paths = {}
for label, sel in (
    ("true W", moved.weights()),
    ("Algorithm 1, defaults", models["Algorithm 1"]),
    ("Algorithm 1 on the true u_ns", given),
):
    q = control.rollout(home, control.selection_policy(sel, task, zero, 2.0, pi_new), 40, 0.05)[0]
    paths[label] = arm.tool(q)[0]
for label, p in paths.items():
    off = float(((p - moved.point) @ moved.normal).abs().max())
    end = float((p[-1] - paths["true W"][-1]).norm())
    print(
        f"{label:29s} max distance to the surface {1e3 * off:5.2f} mm, end {1e3 * end:6.1f} mm from the true"
    )

fig = plt.figure(figsize=(4.5, 3.6))
ax = fig.add_subplot(projection="3d")
for (label, p), style in zip(paths.items(), ("k-", "b--", "g:"), strict=True):
    ax.plot(*p.T.numpy(), style, label=label)
ax.legend(fontsize=7)
ax.set_title("replay of an unseen circle")
plt.tight_layout()
plt.show()

# %% [markdown]
# **What this shows.** The library reads a robot description written by others and gives
# correct Jacobians (finite differences agree to ~1e-10). On these demonstrations neither
# algorithm finds rank 3, and both say so (`AmbiguousRankWarning`, `model.train_info.ambiguous`):
# Algorithm 1 because its candidate-row subsets read no clear rank and the rows it fell back on
# leave a null space of two or more dimensions, where step 1's $\tilde u_{ns}$ is not determined;
# Algorithm 2 because its held-out reading has no clear gap. The flags say what the returned rank
# is worth; the rank itself is the most likely one, not the truth. Given the true $u_{ns}$,
# Algorithm 1 recovers the constraint exactly, and its replay of the unseen circle is the true
# one; the default model's extra rows stop part of the wiping motion. What these data lack is a
# regression that predicts the null-space motion of a held-out demonstration: twelve
# demonstrations in a 7-D joint space are too few. Wider starts (more task motion) make that
# regression worse, not better; the design notes, "Algorithm 1 by subsets", give the
# measurements.
