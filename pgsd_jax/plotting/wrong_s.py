"""PGSD with wrong signs: final cost (top) and the fraction of seeds diverged (bottom) against
the number of wrong entries of S, one marker per variant, from the arrays of
:func:`pgsd_jax.analysis.robustness.summarise` (nothing is computed here). The variants are
spread sideways by a fixed jitter so that equal counts do not hide each other."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

MARKERS = {"original": "*", "flip": "v", "zero": "o", "add": "^", "random": "."}


def figure(summary: dict, kind, n_wrong, pd_cost=None, labels: dict | None = None):
    """summary: :func:`~pgsd_jax.analysis.robustness.summarise`'s dict; kind, n_wrong: (V,)
    per variant; pd_cost: the initial policy's cost (a dashed line) or None; labels: "task",
    "seeds", "steps", "last", "n_cells" for the titles. Returns the figure."""
    labels = labels or {}
    kind, n_wrong = np.asarray(kind), np.asarray(n_wrong)
    per_variant, frac = summary["per_variant"], summary["diverged_fraction"]
    fig, (ax, ax2) = plt.subplots(
        2, 1, figsize=(7, 6.5), sharex=True, gridspec_kw={"height_ratios": [3, 1]}
    )
    jitter = np.random.default_rng(0).uniform(-0.15, 0.15, len(kind))
    for k, mk in MARKERS.items():
        sel = kind == k
        if sel.any():
            x = n_wrong[sel] + jitter[sel]
            ax.scatter(x, per_variant[sel], marker=mk, s=25 if k == "random" else 40, label=k,
                       alpha=0.8)  # fmt: skip
            ax2.scatter(x, frac[sel], marker=mk, s=20)
    ax.plot(summary["n_wrong"], summary["median"], "k-", lw=1, label="median over variants")
    _, lo, hi = summary["original"]
    if np.isfinite(lo):
        ax.axhspan(lo, hi, color="gray", alpha=0.2, label="task's S, 95% CI over seeds")
    if pd_cost is not None:
        ax.axhline(float(pd_cost), color="gray", ls="--", lw=1, label="initial PD")
    ax.set_yscale("log")
    ax.set_ylabel(f"final cost (mean of the last {labels.get('last', '?')} steps; seeds' mean)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    ax2.set_ylabel("seeds diverged")
    ax2.set_xlabel(f"wrong entries of S (of {labels.get('n_cells', '?')} in the cost rows)")
    ax2.set_ylim(-0.05, 1.05)
    ax2.grid(True, alpha=0.3)
    ax.set_title(
        f"{labels.get('task', '')}: PGSD with wrong signs, {labels.get('seeds', '?')} seeds, "
        f"{labels.get('steps', '?')} steps",
        fontsize=9,
    )
    fig.tight_layout()
    return fig
