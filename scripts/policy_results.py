"""Linear against residual-MLP policies: a table and a figure from finished `pgsd run` outputs.

    python scripts/policy_results.py runs/policy_linear runs/policy_residual \
        --labels linear,residual_mlp --figure docs/figures/arm_policy_curves.png

For each run directory (results.npz, meta.json) and method: seeds (diverged), the mean
one-step cost over the last quarter of the run and over the whole run, the evaluation cost of
the learned parameters (one pass, the same evaluation seeds for every run), each as a mean over
seeds with its 95% Student-t CI, the parameter count and the time per update after compiling
(meta.json). Recomputes nothing.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from pgsd_jax import files, stats
from pgsd_jax.plotting import curves


def ci(x) -> str:
    mean, lo, hi = stats.mean_ci_floats(x)
    return f"{mean:.3e} [{lo:.3e}, {hi:.3e}]"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", help="`pgsd run` output directories")
    parser.add_argument("--labels", help="comma-separated names of the runs (default: dir names)")
    parser.add_argument("--figure", help="write the learning curves (95%% CI bands) here")
    args = parser.parse_args()
    labels = args.labels.split(",") if args.labels else [Path(r).name for r in args.runs]
    print(
        "| policy | method | seeds (diverged) | cost, last quarter | cost, whole run | "
        "evaluation cost | parameters | ms / update |"
    )
    print("|---|---|---|---|---|---|---|---|")
    loaded = []
    for run, label in zip(args.runs, labels, strict=True):
        results = files.load_npz(Path(run) / "results.npz")
        meta = json.loads((Path(run) / "meta.json").read_text())
        loaded.append((label, results))
        for name in curves.method_names(results):
            cost, diverged = stats.masked_cost(results, name)
            T = cost.shape[1]
            print(
                f"| {label} | {name} | {len(cost)} ({int(diverged.sum())}) "
                f"| {ci(np.mean(cost[:, -T // 4 :], axis=1))} | {ci(np.mean(cost, axis=1))} "
                f"| {ci(results[f'{name}_eval_cost'][~diverged])} | {meta['n_params'][name]} "
                f"| {meta['update_time_ms'][name]} |"
            )
    if "pd_eval_cost" in loaded[0][1]:
        print(f"\ninitial PD controller, evaluation cost: {ci(loaded[0][1]['pd_eval_cost'])}")
    if args.figure:
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(7, 4.5))
        for label, results in loaded:
            for name in curves.method_names(results):
                curves.band(
                    ax, results[f"{name}_cost"], results[f"{name}_diverged"], f"{name}, {label}"
                )
        curves.cost_axes(ax)
        fig.tight_layout()
        fig.savefig(args.figure, dpi=110)
        print(f"figure: {args.figure}")


if __name__ == "__main__":
    main()
