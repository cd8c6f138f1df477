"""The quadruped's figures from saved results: success rate vs trial (95% CI bands), the
histogram of failures before the first climb, and an image strip of two jumps.

The strip replays two saved trials of seed 0 (start state and u as recorded in results.npz)
in native MuJoCo on the same MJCF to get their trajectories (only outcomes are saved, not
trajectories); its caption gives the label the learner recorded and the replay's own label.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import mujoco
import numpy as np
from matplotlib.colors import ListedColormap

from pgsd_jax import stats
from pgsd_jax.envs.quadruped import jump
from pgsd_jax.envs.quadruped import task as quadruped

BIN = 10


def _methods(results):
    return [k[: -len("_outcome")] for k in results if k.endswith("_outcome")]


def success_rate(out: Path, outcomes: dict) -> Path:
    """success_rate.png: fraction of successful jumps per bin of BIN trials, mean and 95% CI.
    outcomes: per method the (seeds, trials) outcomes of the seeds kept."""
    fig, ax = plt.subplots(figsize=(7, 4.2))
    for name, outcome in outcomes.items():
        if not len(outcome):
            continue
        ok = (outcome == jump.SUCCESS).astype(float)
        per_seed = stats.binned(ok, BIN)
        mean, lo, hi = stats.mean_ci(per_seed)
        t = (np.arange(per_seed.shape[1]) + 0.5) * BIN
        (line,) = ax.plot(t, mean, label=f"{name} ({ok.shape[0]} seeds)")
        ax.fill_between(t, np.clip(lo, 0, 1), np.clip(hi, 0, 1), color=line.get_color(),
                        alpha=0.25, linewidth=0)  # fmt: skip
    ax.set_xlabel("trial (one jump each)")
    ax.set_ylabel(f"successful jumps (fraction per {BIN} trials)")
    ax.set_ylim(0, 1.02)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="lower right")
    ax.set_title("quadruped jump: success rate, 95% CI over seeds")
    fig.tight_layout()
    fig.savefig(out / "success_rate.png", dpi=120)
    plt.close(fig)
    return out / "success_rate.png"


def failures_histogram(out: Path, summaries: dict, paper: int) -> Path:
    """failures_hist.png: failures before the first full three-step climb, per method, beside
    the paper's count ``paper``."""

    fig, ax = plt.subplots(figsize=(6, 4))
    values = {m: s["first_climb"][np.isfinite(s["first_climb"])] for m, s in summaries.items()}
    top = max([v.max() for v in values.values() if v.size] + [paper])
    bins = np.arange(0, top + 3, 2)
    for name, v in values.items():
        n = summaries[name]["first_climb"].size
        ax.hist(v, bins=bins, alpha=0.5, label=f"{name} ({v.size} of {n} seeds climbed)")
    ax.axvline(paper, color="k", ls="--", label=f"paper (LittleDog): {paper}")
    ax.set_xlabel("failures before the first climb of all three steps")
    ax.set_ylabel("seeds")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "failures_hist.png", dpi=120)
    plt.close(fig)
    return out / "failures_hist.png"


def replay_native(env_cfg, start, u):
    """Replay one jump in native MuJoCo: (qpos (T, 7), outcome, peak pitch)."""

    model = quadruped.load_native(env_cfg)
    data = mujoco.MjData(model)
    qpos, qvel = (np.asarray(a) for a in jump.stance(start[0], start[1], env_cfg.height))
    data.qpos[:], data.qvel[:] = qpos, qvel
    n = int(round((env_cfg.t_shift + env_cfg.t_jump) / model.opt.timestep))
    times = np.arange(n) * model.opt.timestep
    ctrl = np.asarray(jump.targets(env_cfg.script, start[0], u, times))
    traj, peak = [], qpos[jump.Q_PITCH]
    for c in ctrl:
        data.ctrl[:] = c
        mujoco.mj_step(model, data)
        traj.append(data.qpos.copy())
        peak = max(peak, data.qpos[jump.Q_PITCH])
    # after mj_step, geom_xpos is the kinematics of the state the last step started from,
    # where MJX's last step reads it too
    foot = data.geom_xpos[model.geom("front_foot").id][::2]
    bumpers = np.stack([data.geom_xpos[model.geom(g).id][::2] for g in ("nose", "rear")])
    riser = jump.STANCE + env_cfg.step_gap
    label = int(jump.classify(peak, foot, bumpers, riser, env_cfg.step_height, env_cfg.flip_pitch))
    return np.array(traj), label, float(peak)


def _draw(ax, q, env_cfg):
    """Stick figure of the robot at qpos q (7,) and the three steps."""
    riser, h = jump.STANCE + env_cfg.step_gap, env_cfg.step_height
    for j in range(3):
        x0 = riser + j * 0.5
        ax.fill([x0, 2.0, 2.0, x0], [j * h, j * h, (j + 1) * h, (j + 1) * h], color="0.82")
    ax.axhline(0, color="k", lw=1)
    body, pitch = np.array([q[0], q[1]]), q[2]
    d = np.array([np.cos(pitch), np.sin(pitch)])
    ax.plot(*np.stack([body - 0.15 * d, body + 0.15 * d]).T, color="C0", lw=4)
    for hip_x, i in ((-jump.HIP_X, 3), (jump.HIP_X, 5)):
        hip = body + hip_x * d
        a1, a2 = pitch + q[i], pitch + q[i] + q[i + 1]
        knee = hip + jump.L * np.array([np.sin(a1), -np.cos(a1)])
        foot = knee + jump.L * np.array([np.sin(a2), -np.cos(a2)])
        ax.plot(*np.stack([hip, knee, foot]).T, "-o", color="C1" if i == 3 else "C2", ms=2)
    ax.set_xlim(-0.35, 0.75)
    ax.set_ylim(-0.03, 0.5)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])


def strip(out: Path, results: dict, env_cfg, frames: int = 8) -> Path | None:
    """jumps.png: one successful and one failed jump of seed 0 of the first method."""
    names = _methods(results)
    if not names or f"{names[0]}_start" not in results:
        return None
    name = names[0]
    outcome, start, u = (results[f"{name}_{k}"][0] for k in ("outcome", "start", "u"))
    rows = []
    for want in (jump.SUCCESS, None):
        hits = np.flatnonzero(outcome == want if want is not None else outcome != jump.SUCCESS)
        if hits.size:
            rows.append(int(hits[0]))
    fig, axes = plt.subplots(len(rows), frames, figsize=(2.0 * frames, 2.2 * len(rows)))
    axes = np.atleast_2d(axes)
    for r, i in enumerate(rows):
        traj, label, peak = replay_native(env_cfg, start[i], float(u[i]))
        for c, k in enumerate(np.linspace(0, len(traj) - 1, frames).astype(int)):
            _draw(axes[r, c], traj[k], env_cfg)
            axes[r, c].set_title(f"t = {k * (env_cfg.t_shift + env_cfg.t_jump) / len(traj):.2f} s",
                                 fontsize=8)  # fmt: skip
        axes[r, 0].set_ylabel(
            f"trial {i}: {jump.OUTCOMES[int(outcome[i])]}\n(replay: {jump.OUTCOMES[label]})\n"
            f"u = {u[i]:.3f} m, b0 = {start[i][0]:.3f} m", fontsize=8
        )  # fmt: skip
    fig.suptitle(f"{name}, seed 0: a successful and a failed jump (native MuJoCo replay)")
    fig.tight_layout()
    fig.savefig(out / "jumps.png", dpi=100)
    plt.close(fig)
    return out / "jumps.png"


def band_map(out, outcome, us, starts) -> Path:
    """band.png: the outcome of every (start, u) jump of a survey, one row per start (sorted by
    its COM shift b0), u (cm) across; green success, grey did not clear, red flipped."""
    outcome, us, starts = np.asarray(outcome), np.asarray(us), np.asarray(starts)
    order = np.lexsort((starts[:, 1], starts[:, 0]))
    colors = ListedColormap(["tab:green", "0.8", "tab:red"])
    fig, ax = plt.subplots(figsize=(8, 0.25 * len(starts) + 1.5))
    du = us[1] - us[0]
    ax.imshow(
        outcome[order], cmap=colors, vmin=0, vmax=2, aspect="auto", interpolation="nearest",
        extent=(100 * (us[0] - du / 2), 100 * (us[-1] + du / 2), len(starts) - 0.5, -0.5),
    )  # fmt: skip
    labels = [f"b0 {100 * b:.1f} cm, v0 {v:.2f} m/s" for b, v in starts[order]]
    ax.set_yticks(range(len(starts)), labels, fontsize=7)
    ax.set_xlabel("u: backward shift of the torso before the jump (cm)")
    ax.set_title("Jump outcome by start and shift (green: front foot on the tread; grey: did "
                 "not clear; red: flipped)", fontsize=9)  # fmt: skip
    fig.tight_layout()
    fig.savefig(Path(out) / "band.png", dpi=120)
    plt.close(fig)
    return Path(out) / "band.png"
