"""The performance profile figure of an aggregate over tasks (computed in
pgsd_jax.analysis.aggregate; drawn here, nothing recomputed).

One line per method: the fraction of (seed, task) runs whose normalised score exceeds tau
(0 = the PD start, 1 = the best method's mean final cost), with its bootstrap band. A line that
lies above another everywhere dominates it stochastically.
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np


def profile_axes(ax, taus, profiles: dict, bands: dict) -> None:
    """Draw the profiles on ``ax``. taus: (K,); profiles: {method: (K,)}; bands: {method:
    (2, K) lower and upper}."""
    taus = np.asarray(taus)
    for name, p in profiles.items():
        (line,) = ax.plot(taus, p, label=name)
        lo, hi = np.asarray(bands[name])
        ax.fill_between(taus, lo, hi, color=line.get_color(), alpha=0.2, linewidth=0)
    for x, text in ((0.0, "PD start"), (1.0, "best method")):
        if taus[0] <= x <= taus[-1]:
            ax.axvline(x, color="gray", ls="--", lw=1)
            ax.text(x, 1.02, text, ha="center", va="bottom", fontsize=8, color="gray")
    ax.set_xlabel(r"normalised score $\tau$ (0: PD start, 1: best method's final cost)")
    ax.set_ylabel(r"fraction of runs with score $> \tau$")
    ax.set_ylim(-0.02, 1.08)
    ax.grid(True, alpha=0.3)
    ax.legend()


def profile_figure(taus, profiles: dict, bands: dict, title: str = ""):
    """A figure with :func:`profile_axes` (the caller saves and closes it)."""
    fig, ax = plt.subplots(figsize=(7, 4.5))
    profile_axes(ax, taus, profiles, bands)
    if title:
        ax.set_title(title, fontsize=10)
    fig.tight_layout()
    return fig
