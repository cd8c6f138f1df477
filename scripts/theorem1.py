"""Theorem 1's second half, measured: the cost PGSD reaches against the exact gradient's, next to
kappa(D) and epsilon from `pgsd compare`, and the exact gradient of the D-scaled cost (Q/D).

    python scripts/theorem1.py [CONFIG] --compare DIR [--seeds N] [--steps T] [--out DIR]

The theorem: if the exact gradient reaches J_Q = eta, PGSD reaches J_Q <= kappa(D) eta + O(eps).
Learning with the exact gradient of J_{Q/D} (the cost PGSD follows when E = 0) separates what D
does (a reweighting of the cost, i.e. a preconditioning) from what E does. Its step sizes are
PGSD's times --scales (the two gradients have the same scale when E = 0).
Writes DIR/theorem1.json, theorem1.md and theorem1.png (learning curves, 95% CI).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from pgsd_jax import estimators, files, stats
from pgsd_jax.estimators import Estimator
from pgsd_jax.estimators.exact import exact_gradient
from pgsd_jax.experiments import config, experiment
from pgsd_jax.plotting import curves as plot


def _ci(x) -> list[float]:
    return [float(v) for v in stats.mean_ci(x)]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("config", nargs="?", default=str(config.default_config_path()))
    p.add_argument("--compare", required=True, help="a `pgsd compare` output dir (compare.npz)")
    p.add_argument("--seeds", type=int)
    p.add_argument("--steps", type=int)
    p.add_argument("--scales", default="0.5,1,2", help="alphas of exact-on-Q/D, x PGSD's alpha")
    p.add_argument("--out", help="default: the --compare dir")
    args = p.parse_args(argv)
    over = [f"seeds={args.seeds}"] * bool(args.seeds) + [f"steps={args.steps}"] * bool(args.steps)
    cfg = config.load(args.config, tuple(over))
    c = files.load_npz(Path(args.compare) / "compare.npz")
    out = Path(args.out or args.compare)
    problem = experiment.build_problem(cfg)
    keys = experiment.seed_keys(cfg)
    D = jnp.asarray(c["D"], problem.S.dtype)
    cp = dict(problem.cost_params)
    scaled_cp = {**cp, "Q": cp["Q"] / D}

    def on_scaled_cost(problem, theta, trace, key):  # the learner still logs J_Q
        return exact_gradient(problem.replace(cost_params=scaled_cp), theta, trace)

    # the exact gradient of the Q/D cost as an estimator of its own, through the public registry
    estimators.register(
        "exact_QoverD", lambda: Estimator("exact_QoverD", on_scaled_cost), replace=True
    )
    runs = {"pgsd": cfg.method["pgsd"], "exact": cfg.method["exact"]}
    for s in [float(x) for x in args.scales.split(",")]:
        alpha = cfg.method["pgsd"].alpha * s
        runs[f"exact_QoverD_a{alpha:g}"] = config.MethodConfig("exact_QoverD", alpha=alpha)
    results, summary = {}, {}
    last = min(cfg.steps, experiment.eval_steps(cfg))
    for name, method in runs.items():
        r, wall = experiment.learn(problem, method, keys, cfg.steps)
        cost = np.array(r.cost, np.float64)
        cost[np.asarray(r.diverged)] = np.nan
        results[f"{name}_cost"], results[f"{name}_diverged"] = cost, np.asarray(r.diverged)
        summary[name] = {
            "alpha": method.alpha,
            "mean_cost_all_steps": _ci(cost.mean(1)),
            f"mean_cost_last_{last}": _ci(cost[:, -last:].mean(1)),
            "diverged": int(np.sum(r.diverged)),
        }
    eta = summary["exact"]["mean_cost_all_steps"][0]
    tab = {
        "kappa_D_cost_rows": float(c["kappa_cost"]),
        "eps_cost_rows_run": float(np.nanmax(c["eps_window"])),
        "eps_cost_rows_median_window": float(np.nanmedian(c["eps_window"])),
        "ratio_pgsd_to_exact": summary["pgsd"]["mean_cost_all_steps"][0] / eta,
        "runs": summary,
    }
    files.save_json(out / "theorem1.json", tab)
    files.save_npz(out / "theorem1_results.npz", results)
    lines = [
        f"# Theorem 1, second half: {cfg.task}, {cfg.seeds} seeds, {cfg.steps} steps",
        "",
        f"kappa(D) on the cost rows {tab['kappa_D_cost_rows']:.2f}; epsilon (cost rows) max "
        f"{tab['eps_cost_rows_run']:.2f}, median window {tab['eps_cost_rows_median_window']:.2f}"
        f" (from {args.compare}/compare.npz)",
        "",
        f"| run | alpha | mean J_Q over all steps [95% CI] | over the last {last} | diverged |",
        "|---|---|---|---|---|",
    ]
    for name, s in summary.items():
        a, b = s["mean_cost_all_steps"], s[f"mean_cost_last_{last}"]
        lines.append(
            f"| {name} | {s['alpha']:g} | {a[0]:.3e} [{a[1]:.3e}, {a[2]:.3e}] | "
            f"{b[0]:.3e} [{b[1]:.3e}, {b[2]:.3e}] | {s['diverged']} |"
        )
    lines += [
        "",
        f"PGSD / exact = {tab['ratio_pgsd_to_exact']:.2f}, against the bound's "
        f"kappa(D) = {tab['kappa_D_cost_rows']:.2f} (+ O(eps), eps >= 1 here).",
    ]
    files.write_atomic(out / "theorem1.md", ("\n".join(lines) + "\n").encode())
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    plot.plot_curves(ax, results, list(runs), bin=20)
    ax.set_title(
        f"{cfg.task}: J_Q of PGSD, exact, and exact on the D-scaled cost (95% CI)", fontsize=9
    )
    fig.tight_layout()
    fig.savefig(out / "theorem1.png", dpi=120)
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
