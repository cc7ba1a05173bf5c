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
# # 3 · The AR10 hand pressing remote-control buttons (§IV-C, Fig. 6)
#
# State $q \in \mathbb{R}^4$: two thumb joints and two middle-finger joints of the AR10 hand
# (`urdf/ar10.urdf`), action $u = \dot q$. The thumb tip presses a point of a remote control
# (task policy $b = k\,(r^* - r_{thumb})$, the speed $k$ random per trajectory) while the middle
# finger settles to a comfort posture resting on the remote (null-space policy
# $\pi = -(q - q^*)$). The constraint selects the thumb-tip coordinates: $A = \Lambda J$ (3 × 4).
#
# This notebook: data → learn the constraint with Algorithm 2 → its rank is **2**, not 3 → press
# the *other* button (never a training target) under the learnt constraint.
#
# **Small data, to run in well under a minute:** 40 + 40 trajectories × 50 steps (paper: 100 +
# 100), step 1 with 30 k-means RBFs and rows with 16 (paper: 50 and 50), one trial. The
# 20-trial experiment is [`experiments/results/ar10.md`](../experiments/results/ar10.md).

# %%
import math
import time

import matplotlib.pyplot as plt
import torch

import torch_constraints as tc

# %config InlineBackend.figure_formats = ["png"]
plt.rcParams.update({"figure.dpi": 72, "font.size": 9})
torch.set_printoptions(precision=4)

from matplotlib.patches import Rectangle

from torch_constraints import control
from torch_constraints.kinematics import KinematicChain
from torch_constraints.systems.ar10 import DEFAULT_URDF, JOINTS, AR10Hand

# %% [markdown]
# ## The hand, the remote, and why the rank is 2
#
# Only the two thumb joints move the thumb tip, so $A = [J_{thumb}\;0]$ has three rows but rank 2,
# and $N = I - A^+A = \mathrm{diag}(0, 0, 1, 1)$ at every state. A correct $\tilde A$ has two rows
# spanning the thumb joints.

# %%
hand = AR10Hand()  # loads urdf/ar10.urdf
print("q =", JOINTS)
for name, c in hand.remote.buttons.items():
    print(f"button {name:4s} at {[round(v, 1) for v in (1e3 * c).tolist()]} mm (wrist frame)")
q = hand.sample_start(3, torch.Generator().manual_seed(0))
print("singular values of A at 3 random states:\n", torch.linalg.svdvals(hand.constraint(q)))
print("true N at the first:\n", hand.projection(q)[0])

# %% [markdown]
# ## Data and learning
#
# The training targets lie on the "temperature down" side of the keypad; the "up" button is
# 13.6 mm beyond the nearest one. Algorithm 2 (no candidate rows), validation by trajectory:

# %%
train = hand.generate(n_traj=40, n_steps=50, seed=0)
test = hand.generate(n_traj=40, n_steps=50, seed=1)
print(f"train X {tuple(train.X.shape)}, gains {train.gain.min():.2f} .. {train.gain.max():.2f}")

t0 = time.perf_counter()
model = tc.learn_constraints(
    train.X, train.U, ns_basis=30, constraint_basis=16, centres="kmeans", groups=train.traj
)
print(f"{model} in {time.perf_counter() - t0:.1f} s")
print("eq. (10) after 0..4 rows:", model.eq10)

# %% [markdown]
# Eq. (10) falls with the first two rows and rises with the third: rank 2. The errors are
# **absolute** here (as in `ar10.md`), and the learnt projection is $\approx\mathrm{diag}(0, 0, 1, 1)$:

# %%
errs = tc.evaluate(model, test.X, test.U, N=test.N, pi=test.pi, u_ns=test.u_ns)
print(", ".join(f"{k} {float(v):.2e}" for k, v in errs.items() if k != "rank"), "| rank", int(errs["rank"]))
torch.set_printoptions(precision=4, sci_mode=False)
print("learnt Ñ at a test state:\n", model.projection(test.X[:1])[0])
torch.set_printoptions(precision=4, sci_mode=None)

# %% [markdown]
# **Why rank 2 (step 1 alone cannot decide).** For this hand eq. (6) has a whole family of exact
# solutions: any projection of $u$ inside the middle-finger plane fits every point. The true
# $u_{ns}$ is the member of largest energy; a partial member makes the data look like a rank-3
# task space, and the paper's steps (`method="paper"`) sometimes return it. The default
# `method="joint"` reads the null space off the data's *predictability spectrum* instead (which
# directions of $u$ the state predicts): two here, the middle finger's.

# %%
print("made by the closed form:", bool(model.train_info.closed_form[0]))
print("predictability spectrum:", model.train_info.predictability[0])

# %% [markdown]
# ## Press the other button
#
# A new task policy drives the thumb tip to the ▲ (temperature up) button, 100 steps from every
# test start state, **form (b)** (`control.projected_policy`): a controller acts through the full
# 6 × 4 Jacobian of both tips, $u' = J^+K(r' - r)$ with the middle tip's target `nan` (free), and the
# projection keeps the task part, $u = (I - \tilde N)u' + \tilde N\pi$. With the true $N$ the same
# law is the true controller.

# %%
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
print(
    "thumb-tip gap learnt vs true rollout, max over the path (mm): "
    f"median {gap.median():.2e}, max {gap.max():.2e}"
)
print(
    "middle tip to its comfort position at the end (mm): "
    f"median {middle.median():.2f}, max {middle.max():.2f}"
)
print(f"within 2 mm of ▲: {(to_button <= 2).double().mean():.0%} of {len(q0)} rollouts")

# %%
fingers = ("index", "middle", "ring", "little")
thumb = [
    "wrist",
    "thumb_mount",
    "thumb_base",
    "thumb_metacarpal",
    "thumb_flex_mount",
    "thumb_distal",
    "thumb_tip",
]


def finger(f):
    return ["palm", f"{f}_proximal", f"{f}_intermediate", f"{f}_distal", f"{f}_tip"]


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
    axes[0].set(
        xlabel="x (mm, across the palm)", ylabel="z (mm, along the fingers)", xlim=(-100, 35), ylim=(-5, 235)
    )
    axes[1].set(xlabel="z (mm)", ylabel="y (mm, palm normal)", xlim=(-5, 235), ylim=(100, -8))
    axes[0].legend(fontsize=7, loc="lower left")
    fig.tight_layout()


for ax, (a, b) in hand_views("learnt", "press ▲ (orange); ▼ blue"):
    for i in range(8):  # thumb-tip paths of 8 rollouts
        for k, c, ls in (("true", "k", "-"), ("learnt", "tab:red", "--")):
            ax.plot(
                tips[k][i, :, a] * 1e3,
                tips[k][i, :, b] * 1e3,
                ls,
                color=c,
                lw=1,
                label=f"thumb tip, {k}" if i == 0 else None,
            )

# %% [markdown]
# Grey: the start posture of rollout 0; black / red dashed: the thumb and middle finger at the
# end under the true / learnt constraint (they coincide), and the thumb-tip paths of 8 rollouts.

# %% [markdown]
# ## Whole behaviour from data: learn π̃ too
#
# The rollouts above reuse the *true* null-space policy $\pi = -(q - q^*)$. It can be learnt from
# the same recording (constraint-consistent learning, Howard et al. 2009): `model.fit_policy(X)`
# fits $\tilde\pi(x) = W_\pi^\top\beta(x)$ (16 k-means RBFs) to step 1's $\tilde u_{ns}$ through the
# learnt projection,
#
# $$\min_{W_\pi}\ \sum_n \lVert \tilde u_{ns,n} - \tilde N_n\,\tilde\pi(x_n)\rVert^2 + \text{ridge},$$
#
# one linear solve. The data show $\pi$ only through $N = \mathrm{diag}(0, 0, 1, 1)$: its thumb
# part (along the constraint) is never observed, and the ridge keeps $\tilde\pi$ small there.
# **NCPE** $=\lVert N(\pi - \tilde\pi)\rVert^2$ is the error that shows in constrained motion;
# **NUPE** $=\lVert \pi - \tilde\pi\rVert^2$ includes the unobservable thumb part, so it stays large
# (both normalised by the variance of the true $\pi$; the NUPE of $\tilde\pi = N\pi$, exact in the
# null space and zero along the constraint, is printed for reference). Replaying the ▲ press
# with $\tilde\pi$ (`model.policy`) in place of `hand.null_space_policy` uses nothing but what was
# learnt; the middle finger, free in the null space, moves by $\tilde\pi$ alone.

# %%
t0 = time.perf_counter()
model.fit_policy(train.X, policy="rbf", policy_basis=16, centres="kmeans")
e = tc.evaluate(model, test.X, test.U, N=test.N, pi=test.pi)
print(
    f"π̃ fitted in {time.perf_counter() - t0:.2f} s;  NCPE {100 * float(e['NCPE']):.3g}, "
    f"NUPE {100 * float(e['NUPE']):.3g}  (×10⁻²)"
)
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
    print(f"  {part:10s} median {d.median():.2e} ({d0.median():.2e}), max {d.max():.2e} ({d0.max():.2e})")

# %%
for ax, (a, b) in hand_views("learnt + π̃", "press ▲ with π̃ learnt too"):
    for i in range(8):  # thumb- and middle-tip paths of 8 rollouts
        for k, c, ls in (("true", "k", "-"), ("learnt + π̃", "tab:red", "--")):
            for s in (slice(0, 3), slice(3, 6)):
                lab = f"tips, {'true A, N, π' if k == 'true' else 'learnt Ñ and π̃'}"
                p = tips[k][i, :, s] * 1e3
                ax.plot(p[:, a], p[:, b], ls, color=c, lw=1, label=lab if i + s.start == 0 else None)

# %% [markdown]
# Grey: the start posture of rollout 0; black / red dashed: the thumb and middle finger at the
# end with the true $A$, $N$, $\pi$ / the learnt $\tilde N$ and $\tilde\pi$, and the thumb- and
# middle-tip paths of 8 rollouts.
#
# Next: [04_your_own_data](04_your_own_data.ipynb) — the same pipeline on a recording of your own.
