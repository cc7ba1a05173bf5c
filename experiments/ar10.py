"""§IV-C of the paper: the AR10 hand presses remote-control buttons (Fig. 6).

Per trial: 100 training and 100 test trajectories of 50 steps (``AR10Hand.generate``: the thumb
tip moves to a random point of the remote's keypad on the temperature-*down* side, with a random
gain; the middle finger moves in the null space to a comfort posture on the remote). Learning
uses the library's defaults with the paper's basis sizes: one ``learn_constraints`` call per
batch, step 1 (eq. 6) with M = 50 k-means RBFs, rows with M = 50 k-means RBFs, rank by eq.
(10); validation splits hold out whole trajectories (``groups``).

Then generalisation (Fig. 6, bottom row): a new task policy presses the temperature-*up*
button, rolled out from the test start states under the learnt and the true constraints with
:func:`torch_constraints.control.projected_policy` (form b: a thumb-tip controller through the
full Jacobian, filtered by N~), and the same for the *down* button (a training-type task).

Writes ``experiments/results/ar10.md`` and ``experiments/results/ar10.png``.

    python experiments/ar10.py [--trials 20] [--batch 5]
"""

from __future__ import annotations

import argparse

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import torch  # noqa: E402
from _common import (  # noqa: E402
    AR10_CRIT,
    AR10_DEFAULT,
    AR10_GAIN_NEW,
    AR10_N_STEPS,
    AR10_N_TRAJ,
    AR10_ROLL_STEPS,
    Batch,
    Timer,
    batched_projection,
    fmt,
    g,
    machine,
    parse_args,
    result_path,
    rollouts,
    tips,
    warm_up,
    write,
)
from matplotlib.patches import Rectangle  # noqa: E402

import torch_constraints as tc  # noqa: E402
from torch_constraints.kinematics import KinematicChain  # noqa: E402
from torch_constraints.systems.ar10 import (  # noqa: E402
    BUTTON_ROTATE,
    DEFAULT_URDF,
    GAIN_RANGE,
    JOINTS,
    TARGET_ROTATE,
    AR10Hand,
)

# Polylines of the figure (URDF link frames, i.e. joint positions, from the wrist).
THUMB_LINKS = [
    "wrist",
    "thumb_mount",
    "thumb_base",
    "thumb_metacarpal",
    "thumb_flex_mount",
    "thumb_distal",
    "thumb_tip",
]
FINGERS = ("index", "middle", "ring", "little")


def finger_links(f: str) -> list[str]:
    return ["palm", f"{f}_proximal", f"{f}_intermediate", f"{f}_distal", f"{f}_tip"]


def errors(N_learnt, U_ns_learnt, test: Batch) -> dict[str, torch.Tensor]:
    """NNCE, NPPE, NPOE (eq. 14–16) per problem, on the test data."""
    return {
        "NNCE": tc.nnce(test.u_ns, U_ns_learnt, test.U),
        "NPPE": tc.nppe(test.N, N_learnt, test.pi, test.U),
        "NPOE": tc.npoe(N_learnt, test.u_ns, test.u_ts, test.U),
    }


def generalise(hand: AR10Hand, model, test: Batch, B: int) -> dict[str, dict[str, torch.Tensor]]:
    """Per button: rollouts under learnt and true constraints from all test start states."""
    comfort_tip = hand.chain.position(hand.q_comfort)[0, 3:]
    out = {}
    for name in ("down", "up"):
        button = hand.remote.buttons[name]
        q_true = rollouts(hand, hand.projection, test.q0, button)
        q_learnt = rollouts(hand, batched_projection(model, B), test.q0, button)
        p_true, p_learnt = tips(hand, q_true), tips(hand, q_learnt)
        gap = (p_learnt[..., :3] - p_true[..., :3]).norm(dim=-1)
        out[name] = {
            "true": (p_true[:, -1, :3] - button).norm(dim=-1),
            "learnt": (p_learnt[:, -1, :3] - button).norm(dim=-1),
            "gap_final": gap[:, -1],
            "gap_max": gap.max(1).values,
            "middle": (p_learnt[:, -1, 3:] - comfort_tip).norm(dim=-1),
            "middle_q": (q_learnt[:, -1, 2:] - hand.q_comfort[2:]).norm(dim=-1),
            "middle_true": (p_true[:, -1, 3:] - comfort_tip).norm(dim=-1),
            "q_true": q_true,
            "q_learnt": q_learnt,
        }
    return out


# ------------------------------------------------------------------------------------- figure
def draw_chain(hand: AR10Hand) -> KinematicChain:
    links = THUMB_LINKS + [lk for f in FINGERS for lk in finger_links(f)]
    links = list(dict.fromkeys(links))
    qc = hand.q_comfort
    # The other fingers (not in the state) are drawn at the middle finger's comfort posture.
    q_fixed = {
        f"{f}_{j}": float(qc[2 + k]) for f in FINGERS if f != "middle" for k, j in enumerate(("mcp", "pip"))
    }
    return KinematicChain(DEFAULT_URDF, links, joints=list(JOINTS), q_fixed=q_fixed)


def draw_hand(
    ax, chain: KinematicChain, q: torch.Tensor, axes, color, lw=2.0, alpha=1.0, others=True, ls="-"
) -> None:
    """Links of the thumb and fingers at ``q`` (4,), projected on coordinates ``axes``."""
    P = chain.transforms(q)[0, :, :3, 3]
    idx = {name: i for i, name in enumerate(chain.end_links)}
    lines = [THUMB_LINKS, ["wrist", "palm"], finger_links("middle")]
    if others:
        lines += [finger_links(f) for f in FINGERS if f != "middle"]
    for k, line in enumerate(lines):
        pts = P[[idx[n] for n in line]][:, axes] * 1000
        c = color if k < 3 else "0.75"
        ax.plot(
            pts[:, 0],
            pts[:, 1],
            ls,
            marker="o",
            color=c,
            lw=lw if k < 3 else 1.2,
            ms=2.5,
            alpha=alpha,
            zorder=3,
        )


def draw_remote(ax, hand: AR10Hand, view: str, new: str) -> None:
    r = hand.remote
    kw = dict(fc="0.93", ec="0.4", lw=1, zorder=0)
    if view == "face":
        ax.add_patch(
            Rectangle((r.x[0] * 1e3, r.z[0] * 1e3), (r.x[1] - r.x[0]) * 1e3, (r.z[1] - r.z[0]) * 1e3, **kw)
        )
    else:
        ax.add_patch(
            Rectangle((r.z[0] * 1e3, r.face_y * 1e3), (r.z[1] - r.z[0]) * 1e3, r.thickness * 1e3, **kw)
        )
    s = r.button_size * 1e3
    for name, c in r.buttons.items():
        a, b = (c[0], c[2]) if view == "face" else (c[2], c[1])
        colour = "tab:orange" if name == new else "tab:blue"
        if view == "face":
            ax.add_patch(
                Rectangle((a * 1e3 - s / 2, b * 1e3 - s / 2), s, s, fc=colour, ec="k", alpha=0.6, zorder=1)
            )
            ax.text(
                a * 1e3,
                b * 1e3 - s,
                "▼ down" if name == "down" else "▲ up",
                ha="center",
                va="top",
                fontsize=7,
            )
        else:
            ax.add_patch(
                Rectangle((a * 1e3 - s / 2, b * 1e3), s, 1.5, fc=colour, ec="k", alpha=0.6, zorder=1)
            )


def figure(hand: AR10Hand, gen: dict, path) -> None:
    chain = draw_chain(hand)
    fig, axes = plt.subplots(2, 2, figsize=(13, 10.5), gridspec_kw={"width_ratios": [1, 1.75]})
    titles = {
        "down": "training-type task: press ▼ (temperature down)",
        "up": "new task: press ▲ (temperature up)",
    }
    for i, name in enumerate(("down", "up")):
        q_t, q_l = gen[name]["q_true"][0], gen[name]["q_learnt"][0]  # trial 0, test trajectory 0
        p_t, p_l = tips(hand, q_t[None])[0] * 1e3, tips(hand, q_l[None])[0] * 1e3
        for j, (view, ax_idx) in enumerate((("face", [0, 2]), ("side", [2, 1]))):
            ax = axes[i, j]
            draw_remote(ax, hand, view, name)
            draw_hand(ax, chain, q_t[0], ax_idx, "0.6", lw=1.5, alpha=0.8)
            draw_hand(ax, chain, q_t[-1], ax_idx, "k", others=False)
            draw_hand(ax, chain, q_l[-1], ax_idx, "tab:red", lw=1.2, others=False, ls="--")
            a, b = ax_idx
            for P, c, ls, lab in ((p_t, "k", "-", "true A"), (p_l, "tab:red", "--", "learnt Ã")):
                ax.plot(P[:, a], P[:, b], ls, color=c, lw=1.8, label=f"thumb tip, {lab}", zorder=4)
                ax.plot(P[:, 3 + a], P[:, 3 + b], ls, color=c, lw=1.0, alpha=0.7, zorder=4)
            ax.plot(p_t[0, a], p_t[0, b], "o", mfc="none", mec="k", ms=6, zorder=5)  # thumb tip at start
            btn = hand.remote.buttons[name] * 1e3
            ax.plot(btn[a], btn[b], "*", color="tab:green", ms=12, zorder=5)
            ax.set_aspect("equal")
            ax.grid(True, alpha=0.3)
            if view == "face":
                ax.set_xlabel("x (mm, across the palm)")
                ax.set_ylabel("z (mm, along the fingers)")
                ax.set_xlim(-100, 35)
                ax.set_ylim(-5, 235)
            else:
                ax.set_xlabel("z (mm, along the fingers)")
                ax.set_ylabel("y (mm, palm normal; remote below)")
                ax.set_xlim(-5, 235)
                ax.set_ylim(100, -8)
            d = gen[name]
            ax.set_title(
                f"{titles[name]}, {'face' if view == 'face' else 'side'} view\n"
                f"thumb tip to button at the end: true {d['true'][0] * 1e3:.2f} mm, "
                f"learnt {d['learnt'][0] * 1e3:.2f} mm",
                fontsize=9,
            )
            if i == 0 and j == 0:
                ax.legend(fontsize=8, loc="lower left")
    fig.suptitle(
        "AR10 hand (§IV-C, Fig. 6): thumb-tip paths under the true (black) and learnt (red) constraints, "
        f"{AR10_ROLL_STEPS} steps;\ngrey: start posture (○ thumb tip); thick lines: thumb and middle finger "
        "at the end; thin: middle-tip path; ★ target button",
        fontsize=10,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    print(f"wrote {path}")


# ------------------------------------------------------------------------------------- main
def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--batch", type=int, default=5, help="trials per batched call")
    ap.add_argument("--out", default="ar10")
    # One thread: on a busy 2-core machine two intra-op threads made FK and the solvers up to
    # 10x slower (as tests/conftest.py notes); batching trials uses the core well enough.
    args = parse_args(ap, argv, threads=1)
    warm_up()
    hand = AR10Hand()
    with Timer() as t_gen:
        trains = hand.generate_many([2 * i for i in range(args.trials)], AR10_N_TRAJ, AR10_N_STEPS)
        tests = hand.generate_many([2 * i + 1 for i in range(args.trials)], AR10_N_TRAJ, AR10_N_STEPS)
    print(
        f"data: {args.trials} x 2 sets of {AR10_N_TRAJ} x {AR10_N_STEPS} in {t_gen.seconds:.1f} s", flush=True
    )
    groups = trains[0].traj
    res = {"default": []}
    sec = {"default": 0.0, "gen": 0.0}
    infos, gens = [], []
    for start in range(0, args.trials, args.batch):
        ids = range(start, min(start + args.batch, args.trials))
        B = len(ids)
        train, test = Batch([trains[i] for i in ids]), Batch([tests[i] for i in ids])
        with Timer() as t0:  # the library as is: one call, both steps
            m = tc.learn_constraints(train.X, train.U, groups=groups, **AR10_DEFAULT)
        e = errors(m.projection(test.X), m.null_space_component(test.X), test)
        res["default"].append({**e, "rank": m.ranks})
        infos.append(m.train_info)
        with Timer() as t3:
            gens.append(generalise(hand, m, test, B))
        sec["default"] += t0.seconds
        sec["gen"] += t3.seconds
        print(
            f"trials {ids.start}-{ids.stop - 1}: {t0.seconds:.0f} s ranks {m.ranks.tolist()} "
            f"NPPE med {g(e['NPPE'].median())}; rollouts {t3.seconds:.0f} s",
            flush=True,
        )
    merged = {k: {m: torch.cat([e[m] for e in v]) for m in v[0]} for k, v in res.items()}
    gen = {
        name: {k: torch.cat([gg[name][k] for gg in gens]) for k in gens[0][name] if not k.startswith("q_")}
        for name in ("down", "up")
    }
    for name in gen:  # the figure's trajectories: trial 0 (first batch), test trajectory 0
        gen[name]["q_true"], gen[name]["q_learnt"] = gens[0][name]["q_true"], gens[0][name]["q_learnt"]
    figure(hand, gen, result_path(f"{args.out}.png"))
    write(f"{args.out}.md", report(args, hand, merged, gen, infos, sec, t_gen.seconds))


def rank_counts(r: torch.Tensor) -> str:
    vals, cnt = torch.unique(r, return_counts=True)
    return ", ".join(f"{int(v)}: {int(c)}" for v, c in zip(vals, cnt, strict=True))


def settings_table(hand: AR10Hand) -> str:
    """The paper's setting beside ours, as Markdown rows."""
    tlo, thi = (hand.thumb_on_face(torch.tensor(TARGET_ROTATE))[1][:, 0] * 1e3).tolist()
    c = hand.chain.position(hand.q_comfort)[0, 3:] * 1e3
    rows = [
        ("state, action", "x = q ∈ R⁴ (thumb 2, middle finger 2 joints), u = q̇",
         "`thumb_rotate, thumb_flex, middle_mcp, middle_pip` of `urdf/ar10.urdf` "
         "(`middle_dip` = 0.49 `middle_pip` + 0.16)"),
        ("constraint", "A = ΛJ ∈ R³ˣ⁴; J ∈ R⁶ˣ⁴ of the thumb and middle tips; Λ: thumb tip x, y, z",
         "the same (`AR10Hand.task`, `LAMBDA`)"),
        ("start states", "q1 ~ U[-115°, -45°], q2 ~ U[20°, 120°], q3 ~ U[0°, 80°], q4 ~ U[-100°, 60°] "
         "(\"within its joint limit\")",
         "those intervals mapped affinely onto the URDF limits: uniform in "
         "[0.85, 2.15] × [0.34, 1.5] × [0.17, 1.57]² rad"),
        ("task policy", "thumb tip to a random point on the remote, speed varied per trajectory",
         f"b = k (r* − r_thumb), k ~ U{list(GAIN_RANGE)} per trajectory, r* on the remote's face, "
         f"thumb-side half of the keypad (x ∈ [{tlo:.1f}, {thi:.1f}] mm)"),
        ("null-space policy", "middle finger to a comfort posture resting on the top of the remote",
         f"π = −(q − q*); at q* the middle tip rests on the face at ({c[0]:.1f}, {c[1]:.1f}, {c[2]:.1f}) mm"),
        ("data", "100 training, 100 test trajectories",
         f"100 + 100 trajectories × {AR10_N_STEPS} steps, Δt = {hand.dt} (5000 points each)"),
        ("step 1", "M = 50 Gaussian RBFs, k-means centres, width = mean distance between centres",
         "`ns_basis=50, centres=\"kmeans\"`; width: see below"),
        ("rows", "Algorithm 2, M = 50 RBFs, eq. (8)",
         "`constraint_basis=50, centres=\"kmeans\"`, library defaults (`row_model=\"auto\"`, "
         "rows by eq. 8, rank by eq. 10)"),
        ("generalisation", "a new task policy presses the other button",
         "the ▲ button, form (b) of `control.projected_policy`, from the 100 test start states "
         "of every trial"),
    ]  # fmt: skip
    return "\n".join(f"| {a} | {b} | {c} |" for a, b, c in rows)


def report(args, hand, merged, gen, infos, sec, gen_seconds) -> str:
    T = args.trials
    rows = []
    labels = {"default": "library defaults, one call per batch"}
    for key, e in merged.items():
        ok = (e["rank"] == 2).double().mean().item()
        rows.append(
            f"| {labels[key]} | {fmt(e['NNCE'], 1)} | {fmt(e['NPPE'], 1)} | {fmt(e['NPOE'], 1)} "
            f"| {ok:.0%} | {rank_counts(e['rank'])} |"
        )
    e = merged["default"]
    rank_ok = (e["rank"] == 2).double().mean().item()
    nppe_med = e["NPPE"].median().item()
    closed = int(sum(int(i.closed_form.sum()) for i in infos))
    ambiguous = int(sum(int(i.ambiguous.sum()) for i in infos))
    rho = torch.cat([i.predictability for i in infos])  # (T, 4) ascending
    gap = (rho[:, 2] / rho[:, 1].abs().clamp_min(1e-16)).log10()

    def stat(x, unit=1e3):
        return f"{g(x.median() * unit)} / {g(x.max() * unit)}"

    gen_rows, fracs = [], {}
    for name, label in (("down", "▼ down (training-type target)"), ("up", "▲ up (new, unseen target)")):
        d = gen[name]
        frac = (d["learnt"] <= AR10_CRIT).double().mean().item()
        frac_t = (d["true"] <= AR10_CRIT).double().mean().item()
        mid = (d["middle"] <= AR10_CRIT).double().mean().item()
        gen_rows.append(
            f"| {label} | {stat(d['true'])} ({frac_t:.0%}) | {stat(d['learnt'])} ({frac:.0%}) "
            f"| {stat(d['gap_final'])} | {stat(d['gap_max'])} | {stat(d['middle'])} ({mid:.0%}) "
            f"| {stat(d['middle_q'], 1.0)} |"
        )
        fracs[name] = (frac, mid)
    up_frac, up_mid = fracs["up"]
    r = hand.remote
    bd, bu = (r.buttons[k] * 1e3 for k in ("down", "up"))
    thi = hand.thumb_on_face(torch.tensor(TARGET_ROTATE[1:]))[1][0, 0] * 1e3
    n_roll = len(gen["up"]["learnt"])

    def mark(ok: bool) -> str:
        return "✓" if ok else "✗"

    face = f"x ∈ [{r.x[0] * 1e3:.0f}, {r.x[1] * 1e3:.0f}], z ∈ [{r.z[0] * 1e3:.0f}, {r.z[1] * 1e3:.0f}]"
    down = f"({bd[0]:.1f}, {bd[1]:.1f}, {bd[2]:.1f}) (`thumb_rotate` = {BUTTON_ROTATE['down']})"
    up = f"({bu[0]:.1f}, {bu[1]:.1f}, {bu[2]:.1f}) (`thumb_rotate` = {BUTTON_ROTATE['up']})"
    cmd = f"python experiments/ar10.py --trials {T} --batch {args.batch}"
    cmd += f" --threads {args.threads}" if args.threads != 1 else ""
    per_trial = sec["default"] / T
    return f"""# AR10 hand (§IV-C, Fig. 6) — learnt task space of remote-control button pressing

![ar10](ar10.png)

Test-set errors are **absolute** (eq. 14–16 as defined, *not* ×10⁻²), **mean ± s.d. (median)**
over **{T} trials** of the whole experiment (new training and test data per trial: seeds 2i and
2i+1 of `AR10Hand.generate`, 100 + 100 trajectories × {AR10_N_STEPS} steps). The paper reports no
numbers for this experiment (only Fig. 6), so there is no "paper" column of results; its
settings are listed beside ours. Made by `{cmd}` ({machine()}).

| setting | paper (§IV-C) | here |
|---|---|---|
{settings_table(hand)}

Remote (wrist frame, mm): the hand is palm-down over the remote; its button face is the plane
y = {r.face_y * 1e3:.0f} (facing the palm), {face}, {r.thickness * 1e3:.0f} mm thick. The
two buttons lie where the thumb tip (two joints: it reaches only a 2-D surface) crosses that
face: ▼ down at {down}, ▲ up at {up}; the training targets stop {bu[0] - thi:.1f} mm short of ▲.
See `torch_constraints/systems/ar10.py` for all choices.

## Learnt constraint (test data, {T} trials)

| setting | NNCE | NPPE | NPOE | rank 2 | ranks (value: trials) |
|---|---|---|---|---|---|
{chr(10).join(rows)}

Seconds for all {T} trials (CPU, batched {args.batch} per call): learning {sec["default"]:.0f} s
({per_trial:.0f} s per trial); data generation {gen_seconds:.0f} s; rollouts {sec["gen"]:.0f} s.

### Why the rank is 2, not 3

A = ΛJ has three rows (the thumb tip's x, y, z) but only the two thumb joints move the thumb
tip: A = [J_thumb 0] with J_thumb ∈ R³ˣ² of full column rank (its smallest singular value is
≥ 0.02 m/rad over the joint limits), so rank A = 2 and its third singular value is exactly 0.
The task space the data reveal is A's 2-D row space, the thumb joints, and N = I − A⁺A =
diag(0, 0, 1, 1) at every state (the ground truth uses `pinv` with `rtol=1e-10`). Three learnt
rows would claim a middle-finger direction for the task as well. Algorithm 2 learns orthonormal
rows, so a correct Ã has 2 rows spanning the thumb joints; Ñ = I − Ã⁺Ã is then the true N
whichever basis of that row space it found. Such an Ã is not A (3 rows, metres per radian);
what matters, and what NPPE/NPOE measure, is N.

### Why the library's default (`method="joint"`) finds rank 2 here

With N constant and separated (thumb | middle finger), the null space is two-dimensional and
eq. (6) has a whole family of exact solutions: for *any* projector P(x) inside the
middle-finger plane, ũ = P(x) u satisfies ũ·(u − ũ) = 0 at every point, and it is a function
of the state because the middle finger's motion u_mid = −(q_mid − q*_mid) is one (the thumb's
is not: it depends on each trajectory's target and gain). P of rank 1 gives about half of the
true u_ns and implies a rank-3 task space that explains the data exactly as well, so step 1
alone cannot decide; with `method="paper"` (and model selection on all points) the same
call returned rank 3 in 4 of 20 trials (design notes, "Null spaces of any dimension"). The
default method first fits the constant closed form (`learn/constant.py`): it reads the null
space off the predictability spectrum, the held-out share of the motion along each
direction that the state does not predict. Here two directions are predictable (the middle
finger) and two are not (the thumb): the
closed form made the fit in {closed} of {T} trials (`train_info.closed_form`), ambiguous in
{ambiguous}; the gap between the second and third spectrum values is 10^{g(gap.min())} at
least (median 10^{g(gap.median())}). No step-1 estimate enters that reading.

## Generalisation: pressing the other button (form b)

Rollouts of {AR10_ROLL_STEPS} Euler steps (Δt = {hand.dt}, gain {AR10_GAIN_NEW}, π as in training) from all
{n_roll} test start states ({T} trials × 100), under the learnt Ñ (`projected_policy(model,
hand.task, target, ...)`: u = (I − Ñ) J⁺K(r′ − r) + Ñπ, J the 6 × 4 Jacobian of both tips, the
middle tip's target NaN = free) and under the true N (the same law with N, which equals
A⁺b′ + Nπ). Values in mm, **median / max** over the rollouts; in brackets the share within
{AR10_CRIT * 1e3:.0f} mm. "Gap": thumb-tip distance between the learnt and the true rollout (at the
end; max over the path). "Middle": the middle tip's distance from its comfort position at the
end (learnt rollout) and ‖q_mid − q*_mid‖ (rad).

| target | thumb tip to button, true | learnt | gap, final | gap, max | middle tip to comfort | ‖q_mid − q*‖ |
|---|---|---|---|---|---|---|
{chr(10).join(gen_rows)}

## Acceptance checks

* learnt rank 2 in {rank_ok:.0%} of {T} trials (≥ 95 %): {mark(rank_ok >= 0.95)}
* NPPE median {g(nppe_med)} ≤ 1e-2 on test data: {mark(nppe_med <= 1e-2)}
* ▲ button within 2 mm under the learnt constraints in {up_frac:.0%} of {n_roll} rollouts
  (≥ 95 %): {mark(up_frac >= 0.95)}
* middle finger at its comfort posture (tip within 2 mm) in {up_mid:.0%} of the ▲ rollouts:
  {mark(up_mid >= 0.95)}

The figure shows trial 0 from test trajectory 0's start state: the hand (links from the URDF's
FK via `KinematicChain.transforms`; index, ring and little finger in light grey at the middle
finger's comfort posture), the remote and its buttons, in a face view (x–z, seen from the palm)
and a side view (z–y, remote below), for the ▼ press (top) and the new ▲ press (bottom).
"""


if __name__ == "__main__":
    main()
