"""Figures from saved results (nothing is recomputed here beyond binning and means).

curves(results, meta) -> the paper's Fig. 4/5 style: average one-step cost against time, one
line per method, shaded 95% confidence band over the seeds that did not diverge. Costs are first
averaged over bins of ``bin`` steps within each seed, then over seeds.

trajectories(results, meta) -> Fig. 2/3 style: the desired path against the path of the initial
PD controller (top) and of each learned controller (below), over one evaluation pass.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from pgsd_jax import files, stats


def method_names(results: dict) -> list[str]:
    return [
        k[: -len("_cost")] for k in results if k.endswith("_cost") and not k.endswith("eval_cost")
    ]


def band(ax, cost, diverged, label: str, bin: int = 20, x_scale: float = 1.0):
    """One line of mean cost vs step (times ``x_scale``: seconds for a step of ``x_scale`` s)
    with its 95% band over the seeds that did not diverge: the percentile bootstrap interval of
    the mean (:func:`pgsd_jax.stats.bootstrap_ci`), which stays positive on the log axis where
    a Student t band's lower edge would not.

    cost: (seeds, T), diverged: (seeds,). Returns the line."""
    cost, diverged = stats.without_diverged(cost, diverged)
    per_seed = stats.binned(cost, bin)
    mean, lo, hi = stats.bootstrap_ci(per_seed)
    t = (np.arange(per_seed.shape[-1]) + 0.5) * bin * x_scale
    (line,) = ax.plot(t, mean, label=f"{label} ({int(np.sum(~diverged))} seeds)")
    ax.fill_between(t, lo, hi, color=line.get_color(), alpha=0.25, linewidth=0)
    return line


def cost_axes(ax, bin: int = 20) -> None:
    """Labels, log scale, grid and legend of a cost-vs-time panel."""
    ax.set_xlabel("time step")
    ax.set_ylabel(f"average cost (mean over {bin}-step bins)")
    ax.set_yscale("log")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()


def plot_curves(ax, results: dict, methods=None, bin: int = 20, label_suffix=""):
    """Draw mean cost vs step with 95% CI bands for ``methods`` on ``ax``."""
    for name in methods or method_names(results):
        band(ax, results[f"{name}_cost"], results[f"{name}_diverged"], f"{name}{label_suffix}", bin)
    if "pd_eval_cost" in results:
        ax.axhline(
            np.mean(results["pd_eval_cost"]), color="gray", ls="--", lw=1, label="initial PD"
        )
    cost_axes(ax, bin)


def curves(out: str | Path, methods=None, name: str = "curves.png", title: str = "", bin: int = 20):
    """Write ``name`` (cost vs time, 95% CI) from ``out``/results.npz. Returns the path."""
    out = Path(out)
    results = files.load_npz(out / "results.npz")
    fig, ax = plt.subplots(figsize=(7, 4.5))
    plot_curves(ax, results, methods, bin)
    ax.set_title(title or "average cost vs time, 95% CI over seeds")
    fig.tight_layout()
    fig.savefig(out / name, dpi=120)
    plt.close(fig)
    return out / name


def trajectories(out: str | Path, methods=None, name: str = "trajectory.png", units=None):
    """Write ``name``: desired path vs PD and vs each learned controller (seed 0, one pass);
    ``units`` of the task's positions for the axis labels (e.g. "m"), if it has any."""
    out = Path(out)
    results = files.load_npz(out / "results.npz")
    fig = trajectory_figure(results, methods, units=units)
    if fig is None:
        return None
    fig.savefig(out / name, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return out / name


def trajectory_figure(results: dict, methods=None, labels=None, units=None):
    """The figure of :func:`trajectories` from a results dict (None without positions);
    ``labels`` maps a method to its panel title (default 'learned: METHOD'). Positions are the
    task's ``position`` points, in ``units`` where given (the arm's hand and the car's centre
    are in metres)."""
    if "ref_xy" not in results:
        return None
    methods = [m for m in (methods or method_names(results)) if f"{m}_eval_xy" in results]
    labels = labels or {}
    rows = [("initial PD", "pd")] + [(labels.get(m, f"learned: {m}"), m) for m in methods]
    fig, axes = plt.subplots(
        len(rows), 1, figsize=(5.5, 3.4 * len(rows)), sharex=True, sharey=True, layout="constrained"
    )
    axes = np.atleast_1d(axes)
    for ax, (title, key) in zip(axes, rows, strict=True):
        ref = results["ref_xy"]
        ax.plot(ref[:, 0], ref[:, 1], "k--", lw=1.5, label="desired")
        xy = results[f"{key}_eval_xy"]
        cost = np.mean(results[f"{key}_eval_cost"])
        ax.plot(xy[:, 0], xy[:, 1], lw=1.2, label=title)
        ax.set_title(f"{title} (mean one-step cost {cost:.2e})", fontsize=9)
        ax.set_aspect("equal")
        ax.set_ylabel(f"y ({units})" if units else "y")
        ax.legend(loc="best", fontsize=8)
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel(f"x ({units})" if units else "x")
    return fig
