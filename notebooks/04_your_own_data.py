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
# # 4 · Your own data: files, tensorboard, saved models
#
# A recording is a table of states $x$ and actions $u$ — nothing else is needed. This notebook
# uses a simulated recording as a stand-in for yours:
#
# write a CSV → `tc.read_recording` → `tc.learn_constraints(..., log_dir=...)` → look at the
# tensorboard logs → `model.save` / `tc.load`.
#
# Everything is written to `notebooks/runs/` (ignored by git).

# %%
import time

import matplotlib.pyplot as plt
import torch

import torch_constraints as tc

# %config InlineBackend.figure_formats = ["png"]
plt.rcParams.update({"figure.dpi": 72, "font.size": 9})
torch.set_printoptions(precision=4)

import shutil
from pathlib import Path

import numpy as np

from torch_constraints.systems.planar_arm import PlanarArm

WORK = Path("runs")
WORK.mkdir(exist_ok=True)

# %% [markdown]
# ## The file formats
#
# * **CSV**: a header row and columns `x0 … x{P-1}` (state), `u0 … u{Q-1}` (action) and optionally
#   `group` (an integer label per row, e.g. the trajectory or demonstration; validation then
#   holds out whole groups).
# * **.npz**: arrays `X (N, P)`, `U (N, Q)`, optional `groups (N,)`, and optional ground truth for
#   evaluation: `N (N, Q, Q)`, `pi`, `u_ns`, `u_ts (N, Q)`.
#
# Here: 15 trajectories of the three-link arm with the task space $(x, \psi)$ as "your" recording
# (no ground truth in the CSV), and a second set with ground truth as an `.npz` test file.

# %%
arm = PlanarArm()
rec = arm.generate("xpsi", n_traj=15, n_steps=50, seed=0)
tc.io.write_csv(WORK / "data.csv", rec.X, rec.U, groups=rec.traj)

ref = arm.generate("xpsi", n_traj=15, n_steps=50, seed=1)
ref.to_npz(WORK / "test.npz")  # X, U, groups and the ground truth N, pi, u_ns, u_ts

print("".join((WORK / "data.csv").open().readlines()[:3]))

# %% [markdown]
# ## Read and learn
#
# `tc.read_recording` checks the file (columns, shapes, NaN/Inf, integer groups) and raises a
# one-line `ValueError` naming the file and the problem. With `log_dir=`, the call writes a
# tensorboard run folder `log_dir/run_name` (an existing folder of that name gets a `-2`, `-3`, …
# suffix; this notebook removes its previous run first).

# %%
data = tc.read_recording(WORK / "data.csv")
print(f"X {data.X.shape}, U {data.U.shape}, groups {np.unique(data.groups).size}, truth: {list(data.truth)}")

shutil.rmtree(WORK / "own_data", ignore_errors=True)
t0 = time.perf_counter()
model = tc.learn_constraints(
    data.X,
    data.U,
    groups=data.groups,
    ns_basis=30,
    constraint_basis=16,
    centres="kmeans",
    log_dir=WORK,
    run_name="own_data",
    progress=False,
)
print(f"{model} in {time.perf_counter() - t0:.1f} s; run folder: {model.run_dir}")

# %% [markdown]
# Without ground truth, the rank curve eq. (10) (`model.eq10`) is what tells you how many task
# dimensions the data show. With a test file that has ground truth, `tc.evaluate` gives the
# errors (eq. 14–16); `log_dir=True` also writes them into the model's run (`eval/…` tags):

# %%
print("eq. (10) after 0..3 rows:", model.eq10)
test = tc.read_recording(WORK / "test.npz")
errs = tc.evaluate(model, test.X, test.U, **test.truth, log_dir=True)  # N=, pi=, u_ns=, u_ts=
print(
    f"rank {int(errs['rank'])}, " + ", ".join(f"{k} {float(v):.3e}" for k, v in errs.items() if k != "rank")
)

# %% [markdown]
# ## Tensorboard
#
# From the repository root, in a terminal:
#
# ```bash
# tensorboard --logdir notebooks/runs
# ```
#
# and open http://localhost:6006 (inside Jupyter: `%load_ext tensorboard` then
# `%tensorboard --logdir runs`). What a run holds (see `torch_constraints/monitor.py`):
# `step1/eq6/…` (eq. 6 per solver iteration), `rows/…` (each row's objective per iteration),
# `rank/eq10` (eq. 10 after s rows), `rank/chosen`, the hyper-parameters, figures
# (`figures/rank_curve`), and `eval/…` from `tc.evaluate`. The same data, read back here with
# tensorboard's `EventAccumulator`:

# %%
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

ea = EventAccumulator(model.run_dir, size_guidance={"scalars": 0, "images": 0})
ea.Reload()
tags = ea.Tags()
print(f"{len(tags['scalars'])} scalar tags, e.g.:")
for t in [t for t in tags["scalars"] if not t.startswith("rows/")] + [
    t for t in tags["scalars"] if t.startswith("rows/")
][:3]:
    print("  ", t)
print("images:", tags["images"], "(shown below)")
print("rank/eq10:", [f"{e.value:.3g}" for e in ea.Scalars("rank/eq10")])
print(
    "rank/chosen:",
    ea.Scalars("rank/chosen")[0].value,
    "  eval/NPPE:",
    f"{ea.Scalars('eval/NPPE')[0].value:.3g}",
)

# %%
from IPython.display import Image

Image(
    ea.Images("figures/rank_curve")[0].encoded_image_string, width=320
)  # the figure as tensorboard shows it

# %%
# %matplotlib inline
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

# %% [markdown]
# ## Save, load, predict
#
# The model file holds everything needed for predictions (an Algorithm 1 model's `features`
# are code, passed again as `tc.load(path, features=...)`, unless they are a
# `tc.JacobianRows(urdf, link)`, which the file holds).

# %%
model.save(WORK / "model.pt")
same = tc.load(WORK / "model.pt")
print(same, same.config)
Xq = test.X[:5]
for name in ("constraint", "projection", "null_space_component"):
    print(name, "identical:", torch.equal(getattr(model, name)(Xq), getattr(same, name)(Xq)))
print("Ñ at the first test state:\n", same.projection(Xq)[0])

# %% [markdown]
# ## The same from the command line
#
# The package's command-line tool does these steps on files (not run here). In the simplest form,
#
# ```bash
# cd notebooks/runs
# torch-constraints fit data.csv --out model.pt --log-dir runs
# torch-constraints evaluate model.pt test.npz
# ```
#
# and with this notebook's settings `fit data.csv --out model.pt --ns-basis 30 --constraint-basis 16
# --centres kmeans --log-dir . --run-name own_data_cli`. `fit` reads a recording (`.csv` or `.npz`; a
# `group` column / `groups` array is used for validation), learns, and saves the model (and a
# sidecar `model.pt.json`), with a tensorboard run under `--log-dir`; Algorithm 1 takes
# `--features jacobian --urdf FILE --link NAME`. `evaluate` prints the rank, eq. (10) on the file
# and the errors its ground truth allows. See `torch-constraints fit --help`.
