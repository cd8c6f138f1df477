"""Figures of a sweep's store, drawn from arrays the store's reader gathered
(:mod:`pgsd_jax.experiments.sweeps.table`): learning curves per task panel and the
performance profile of an aggregate. Nothing is read or recomputed here."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt

from pgsd_jax.plotting import curves as plot
from pgsd_jax.plotting import profile as profile_plot


def save(fig, out: str | Path) -> Path:
    """Write ``fig`` to ``out`` (png, parents created), close it; returns the path."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


def curves_figure(panels: dict, bin: int = 20, title: str = ""):
    """One panel per task, one line per entry: panels = {task: {"lines": {label: (cost
    (seeds, T), diverged (seeds,))}, "pd": mean PD cost or None}}. Returns the figure."""
    fig, axes = plt.subplots(1, len(panels), figsize=(7 * len(panels), 4.5), squeeze=False)
    for ax, (task, panel) in zip(axes[0], panels.items(), strict=True):
        for name, (cost, diverged) in panel["lines"].items():
            plot.band(ax, cost, diverged, name, bin)
        if panel.get("pd") is not None:  # one PD baseline shared by every cell of the panel
            ax.axhline(panel["pd"], color="gray", ls="--", lw=1, label="initial PD")
        plot.cost_axes(ax, bin)
        ax.set_title(title or f"{task}: average cost, 95% CI over seeds")
    fig.tight_layout()
    return fig


def profile_figure(taus, profiles: dict, bands: dict, title: str):
    """The performance profile (:func:`pgsd_jax.plotting.profile.profile_figure`)."""
    return profile_plot.profile_figure(taus, profiles, bands, title=title)
