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


FIG5 = ("pgsd", "exact", "lqr")


BIN = 20


def _figure(out: Path, results, methods, name: str, title: str):
    present = [m for m in methods if f"{m}_cost" in results]
    if len(present) < 2:
        return None
    fig, ax = plt.subplots(figsize=(7, 4.5))
    plot.plot_curves(ax, results, present, BIN)
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(out / name, dpi=120)
    plt.close(fig)
    return out / name


def figures(out: str | Path, seeds: int) -> list[Path]:
    """Write fig4.png and fig5.png (where their methods ran) from out/results.npz."""
    out = Path(out)
    results = files.load_npz(out / "results.npz")
    made = [
        _figure(
            out,
            results,
            FIG4,
            "fig4.png",
            f"PGSD vs model-free estimators: average cost, 95% CI over {seeds} seeds",
        ),
        _figure(
            out,
            results,
            FIG5,
            "fig5.png",
            f"PGSD vs model-based methods: average cost, 95% CI over {seeds} seeds",
        ),
    ]
    return [p for p in made if p is not None]
