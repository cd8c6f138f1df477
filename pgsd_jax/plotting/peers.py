"""The figure of ``pgsd peers``: each method's evaluation cost against environment steps and
against wall time (log-log), its seed mean with the 95% CI band, from the arrays the procedure
wrote (``peers.npz``: M_steps, M_mean, M_lo, M_hi, M_wall); nothing is recomputed here.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np


def figure(arrays: dict, methods, labels: dict | None = None, title: str = ""):
    """Two panels (cost vs env steps; vs wall time, compile excluded) for ``methods``, the
    start cost (``start_cost``) and PGSD's final mean (``target``) as lines where present.
    Points at x = 0 are left out (log x). Returns the figure."""
    labels = labels or {}
    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 4.6), sharey=True)
    plotted = {a: False, b: False}
    for name in methods:
        mean, lo, hi = (np.asarray(arrays[f"{name}_{k}"]) for k in ("mean", "lo", "hi"))
        label = f"{labels.get(name, name)} ({np.shape(arrays[f'{name}_cost'])[0]} seeds)"
        for ax, key in ((a, "steps"), (b, "wall")):
            x = np.asarray(arrays[f"{name}_{key}"])
            keep = x > 0  # log x: a run of one brax epoch has no steady wall time after it
            plotted[ax] |= bool(keep.any())
            (line,) = ax.plot(x[keep], mean[keep], ".-", ms=4, label=label)
            ax.fill_between(x[keep], lo[keep], hi[keep], color=line.get_color(), alpha=0.2, lw=0)
    for ax, xlabel in (
        (a, "environment steps (simulated, per learner)"),
        (b, "wall time (s) per learner, compile excluded"),
    ):
        if "start_cost" in arrays:
            ax.axhline(float(arrays["start_cost"]), color="gray", ls="--", lw=1, label="start")
        if "target" in arrays:
            ax.axhline(float(arrays["target"]), color="k", ls=":", lw=1, label="PGSD's final")
        ax.set_xscale("log" if plotted[ax] else "linear")
        ax.set_yscale("log")
        ax.set_xlabel(xlabel)
        ax.grid(True, which="both", alpha=0.3)
    a.set_ylabel("mean one-step cost of an evaluation pass")
    a.legend(fontsize=7)
    fig.suptitle(title or "PGSD and peers, same evaluation (95% CI over seeds)")
    fig.tight_layout()
    return fig


def plot(arrays: dict, methods, out: str | Path, labels: dict | None = None, title: str = ""):
    """Write :func:`figure` to ``out`` (a .png path). Returns the path."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig = figure(arrays, methods, labels, title)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out
