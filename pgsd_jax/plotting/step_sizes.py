"""The step-size figure: each method's final cost against its step size, from tuning grids.

One line per method (its own step sizes, log x): the mean final cost of the tuning seeds with
its 95% CI (percentile bootstrap: positive on the log axis) as error bars, filled markers
where every tuning seed was stable, open where one was not (diverged or ended worse than
without learning), the chosen step circled, and each method's cost without learning as a
dotted line. Drawn from the curves of
:func:`pgsd_jax.experiments.procedures.tune_record.grid_curve`; nothing is recomputed here.
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np


def step_size_figure(curves: list[dict], labels: dict | None = None, title: str = ""):
    """The figure for ``curves`` (grid_curve's dicts); ``labels``: method -> legend text."""
    labels = labels or {}
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for i, c in enumerate(curves):
        color = f"C{i}"
        alpha = np.asarray(c["alpha"], float)
        final = np.asarray(c["final"], float)
        mean, lo, hi = final[:, 0], final[:, 1], final[:, 2]
        err = np.stack([np.nan_to_num(mean - lo), np.nan_to_num(hi - mean)])
        stable = np.asarray(c["stable"], bool)
        name = labels.get(c["method"], c["method"])
        ax.errorbar(alpha, mean, yerr=err, color=color, lw=1, capsize=2, label=name)
        ax.plot(alpha[stable], mean[stable], "o", color=color, ms=5)
        ax.plot(alpha[~stable], mean[~stable], "o", mfc="white", color=color, ms=5)
        at = int(np.argmin(np.abs(alpha - c["chosen"])))
        ax.plot(alpha[at], mean[at], "o", mfc="none", color="k", ms=12, mew=1.5)
        ax.axhline(c["reference"][0], color=color, ls=":", lw=1)
    ax.plot([], [], "o", color="gray", label="stable on every tuning seed")
    ax.plot([], [], "o", mfc="white", color="gray", label="a tuning seed unstable")
    ax.plot([], [], "o", mfc="none", color="k", ms=12, label="chosen step size")
    ax.plot([], [], ":", color="gray", label="without learning")
    ax.set_xscale("log")
    means = np.concatenate([np.asarray(c["final"], float)[:, 0] for c in curves])
    if np.all(means[np.isfinite(means)] > 0):
        ax.set_yscale("log")
    ax.set_xlabel("step size alpha")
    ax.set_ylabel("final cost (mean over the tuning seeds, 95% CI)")
    if title:
        ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig
