"""The paper's comparison figures of the arm, from a run's saved results (nothing recomputed).

    fig4.png    average cost vs time for PGSD and the model-free baselines (REINFORCE with and
                without resets, finite differences): the paper's Fig. 4
    fig5.png    PGSD vs the exact gradient vs LQR: the paper's Fig. 5

Each figure is drawn when at least two of its methods are in the run.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt

from pgsd_jax import files
from pgsd_jax.plotting import curves as plot

FIG4 = ("pgsd", "reinforce", "reinforce_noreset", "finite_diff")
"""The methods of the paper's Fig. 4 (PGSD against the model-free estimators)."""
FIG5 = ("pgsd", "exact", "lqr")
"""The methods of Fig. 5 (PGSD against the exact gradient and LQR)."""
BIN = 20


def figure(results: dict, methods, title: str):
    """The figure of ``methods`` (those of them in ``results``): one curve per method, mean
    cost per BIN-step bin with its band, the PD start dashed; None with fewer than two."""
    present = [m for m in methods if f"{m}_cost" in results]
    if len(present) < 2:
        return None
    fig, ax = plt.subplots(figsize=(7, 4.5))
    plot.plot_curves(ax, results, present, BIN)
    ax.set_title(title)
    fig.tight_layout()
    return fig


def figures(out: str | Path, seeds: int) -> list[Path]:
    """Write fig4.png and fig5.png (where their methods ran) from out/results.npz."""
    out = Path(out)
    results = files.load_npz(out / "results.npz")
    band = f"average cost, 95% bootstrap band over {seeds} seeds"
    made = []
    for methods, name, title in (
        (FIG4, "fig4.png", f"PGSD vs model-free estimators: {band}"),
        (FIG5, "fig5.png", f"PGSD vs model-based methods: {band}"),
    ):
        fig = figure(results, methods, title)
        if fig is not None:
            fig.savefig(out / name, dpi=120)
            plt.close(fig)
            made.append(out / name)
    return made
