"""The car's figures (the paper's Fig. 7-9), from a run's saved results.npz only.

fig7.png  the desired path and the initial PD controller's path (seed 0's evaluation lap)
fig8.png  the desired path and the path driven during the lap that starts after ``after_s``
          seconds of PGSD learning (from the learning run itself, the seed of median cost on
          that lap: a typical one)
fig9.png  average one-step cost against time (s), 95% CI (Student t) over the seeds that did
          not diverge, one line per method, the PD controller's mean cost dashed
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from pgsd_jax import files
from pgsd_jax.plotting.curves import band, method_names


def _path_axes(ax, ref_xy, xy, label, title):
    ax.plot(ref_xy[:, 0], ref_xy[:, 1], "k--", lw=1.5, label="desired")
    ax.plot(xy[:, 0], xy[:, 1], lw=1.3, label=label)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title(title, fontsize=10)


def fig7(results: dict, out: Path) -> Path:
    fig, ax = plt.subplots(figsize=(7, 4.2))
    cost = float(np.mean(results["pd_eval_cost"]))
    _path_axes(
        ax, results["ref_xy"], results["pd_eval_xy"], f"initial PD (mean cost {cost:.3f})",
        "Fig. 7: desired trajectory and the initial PD controller (one lap)",
    )  # fmt: skip
    fig.tight_layout()
    fig.savefig(out / "fig7.png", dpi=120)
    plt.close(fig)
    return out / "fig7.png"


def learned_lap(results: dict, method: str, start: int, period: int):
    """(seed, xy (period, 2), mean cost) of the lap of ``method``'s learning run that starts at
    step ``start``: the non-diverged seed whose cost on that lap is the median."""
    cost = np.asarray(results[f"{method}_cost"], np.float64)[:, start : start + period]
    ok = ~np.asarray(results[f"{method}_diverged"], bool)
    lap = np.where(ok, cost.mean(axis=1), np.nan)
    order = np.argsort(np.where(np.isfinite(lap), lap, np.inf))[: int(ok.sum())]
    seed = int(order[len(order) // 2]) if len(order) else 0
    return seed, results[f"{method}_xy"][seed, start : start + period], float(lap[seed])


def fig8(results: dict, out: Path, period: int, dt: float, after_s: float = 20.0,
         method: str = "pgsd") -> Path | None:  # fmt: skip
    if f"{method}_xy" not in results:
        return None
    steps = results[f"{method}_xy"].shape[1]
    start = min(int(round(after_s / dt)), max(0, steps - period))
    seed, xy, cost = learned_lap(results, method, start, period)
    fig, ax = plt.subplots(figsize=(7, 4.2))
    _path_axes(
        ax, results["ref_xy"], xy,
        f"{method}, seed {seed} (median), mean cost {cost:.3f}",
        f"Fig. 8: the lap from {start * dt:.0f} s to {(start + period) * dt:.0f} s of "
        f"{method} learning",
    )  # fmt: skip
    fig.tight_layout()
    fig.savefig(out / "fig8.png", dpi=120)
    plt.close(fig)
    return out / "fig8.png"


def fig9(results: dict, out: Path, dt: float, bin_s: float = 1.0) -> Path:
    width = max(1, int(round(bin_s / dt)))
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for name in method_names(results):
        band(ax, results[f"{name}_cost"], results[f"{name}_diverged"], name, width, dt)
    if "pd_eval_cost" in results:
        pd = float(np.mean(results["pd_eval_cost"]))
        ax.axhline(pd, color="gray", ls="--", lw=1, label=f"initial PD ({pd:.3f})")
    ax.set_xlabel("time (s)")
    ax.set_ylabel(f"average one-step cost ({bin_s:g} s bins)")
    ax.set_yscale("log")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    ax.set_title("Fig. 9: RC car, average cost vs time, 95% bootstrap band", fontsize=10)
    fig.tight_layout()
    fig.savefig(out / "fig9.png", dpi=120)
    plt.close(fig)
    return out / "fig9.png"


def write_all(out_dir, cfg) -> list[Path]:
    """fig7, fig8, fig9 under out_dir from out_dir/results.npz; cfg: the ExperimentConfig."""
    out = Path(out_dir)
    results = files.load_npz(out / "results.npz")
    env = cfg.env
    written = [fig7(results, out), fig9(results, out, env.control_dt)]
    methods = [m for m in method_names(results) if f"{m}_xy" in results]
    if methods:
        method = "pgsd" if "pgsd" in methods else methods[0]
        written.append(fig8(results, out, env.period, env.control_dt, method=method))
    return [p for p in written if p is not None]
