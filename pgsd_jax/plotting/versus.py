"""A quantity against a numeric setting: final cost and steps to target, lines and references.

``plot(data, out)`` draws what :func:`pgsd_jax.experiments.sweeps.versus.versus` returns: one line
with
95% CI bars per swept setting (log x), a flat line with its CI band per reference, and each
crossing of a line with a reference marked (x) on the reference's line.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np


def _panel(ax, data, key, lo_key, hi_key, ylabel):
    refs = list(data["references"].items())
    for name, points in data["lines"].items():
        xs = np.array([p[0] for p in points])
        y = np.array([p[1][key] for p in points], np.float64)
        lo = np.array([p[1][lo_key] for p in points], np.float64)
        hi = np.array([p[1][hi_key] for p in points], np.float64)
        err = np.stack([np.nan_to_num(y - lo), np.nan_to_num(hi - y)])
        ax.errorbar(xs, y, yerr=err, marker="o", capsize=3, label=name)
    for i, (name, row) in enumerate(refs):
        color = f"C{(len(data['lines']) + i) % 10}"
        if np.isfinite(row[key]):
            ax.axhline(row[key], color=color, linestyle="--", label=name)
            if np.isfinite(row[lo_key]):
                ax.axhspan(row[lo_key], row[hi_key], color=color, alpha=0.12, linewidth=0)
    ax.set_xscale("log")
    ax.set_ylabel(ylabel)
    ax.grid(True, which="both", alpha=0.3)


def plot(data: dict, out: str | Path) -> Path:
    """Two panels (final cost; steps to the task's target) against ``data['x']``."""
    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 6))
    _panel(a, data, "final", "lo", "hi", "final cost (mean, 95% CI)")
    _panel(b, data, "to_target", "to_target_lo", "to_target_hi", "steps to target (mean, 95% CI)")
    values = [r["final"] for r in data["references"].values()]
    values += [p[1]["final"] for points in data["lines"].values() for p in points]
    values = np.asarray([v for v in values if np.isfinite(v) and v > 0])
    if values.size and values.max() > 10 * values.min():  # log only across a decade or more
        a.set_yscale("log")
    for c in data["comparisons"]:  # a crossing: where a line meets a reference's mean
        ref = data["references"][c["reference"]]["final"]
        for v in c["crossings"]:
            a.plot([v], [ref], marker="x", color="k", markersize=9, linestyle="none")
    xs = sorted({p[0] for points in data["lines"].values() for p in points})
    for ax in (a, b):
        ax.set_xlabel(data["x"])
        ax.set_xticks(xs, [f"{v:g}" for v in xs], fontsize=8)
        ax.minorticks_off()
    a.set_title("x: a line crosses a reference's mean (values: pgsd plot --x)", fontsize=9)
    handles, labels = a.get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=2, fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.06 + 0.035 * ((len(labels) + 1) // 2), 1, 1))
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out
