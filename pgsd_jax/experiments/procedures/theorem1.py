"""``pgsd theorem1``: Theorem 1's second half measured on a config, beside a ``pgsd compare``.

The theorem: with every closed-loop Jacobian J = D (S + E), if the exact gradient reaches
J_Q = eta, PGSD reaches J_Q <= kappa(D) eta + O(epsilon). With E = 0, PGSD's estimate is the
exact gradient of the D-scaled cost J_{Q/D} (:func:`pgsd_jax.analysis.theorem1.scaled_cost_exact`),
so learning with that gradient separates what D does (a reweighting of the cost: a
preconditioning) from what E does. Three kinds of run, the same seeds and noise:

    pgsd          the config's [method.pgsd]
    exact         the config's [method.exact]
    exact_QoverD  the exact gradient of J_{Q/D}, at PGSD's step size times each of ``scales``
                  (the two gradients have the same scale when E = 0); D, kappa(D) and epsilon
                  are read from the compare's compare.npz (its cost rows)

Every run logs J_Q, the one-step cost of the config's own Q. A run's numbers: the mean one-step
cost over all steps and over the last ``last`` steps (one evaluation pass), per seed, then the
mean with its 95% CI over the seeds that did not diverge (:func:`pgsd_jax.stats.mean_ci_floats`).
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import jax
import numpy as np

from pgsd_jax import files, stats
from pgsd_jax.analysis import theorem1
from pgsd_jax.experiments import experiment
from pgsd_jax.experiments.config import ExperimentConfig
from pgsd_jax.learning.learn import make_learner
from pgsd_jax.learning.seeds import over_seeds

SCALED = "exact_QoverD"


def load_compare(directory: str | Path) -> dict:
    """The arrays of ``directory``/compare.npz (a ``pgsd compare --out DIR``); ValueError naming
    --compare when there is none."""
    path = Path(directory) / "compare.npz"
    if not path.is_file():
        raise ValueError(
            f"--compare: no compare.npz in {directory}; expected the --out directory of a "
            "`pgsd compare` run on the same config"
        )
    return files.load_npz(path)


def check_scales(scales) -> list[float]:
    """The step-size factors as floats, each finite and positive; ValueError naming --scales."""
    try:
        out = [float(s) for s in scales]
    except (TypeError, ValueError):
        raise ValueError(f"--scales: expected numbers like 0.5,1,2, got {scales!r}") from None
    if not out or not all(np.isfinite(s) and s > 0 for s in out):
        raise ValueError(f"--scales: expected positive factors of PGSD's step size, got {out}")
    return out


def run_name(alpha: float) -> str:
    """The name of the exact_QoverD run at step size ``alpha``: 'exact_QoverD_a0.05'."""
    return f"{SCALED}_a{alpha:g}"


def learn_with(problem, estimator, optimizer, keys, steps: int, seed_batch=None):
    """Learn with an estimator value (not a registered name) over all seeds: keys (seeds, 2).
    Returns (the learner's Result as numpy arrays, wall seconds)."""
    learner = make_learner(estimator, optimizer, steps // problem.H)
    start = time.perf_counter()
    result = jax.device_get(jax.jit(over_seeds(learner.run, seed_batch))(keys, problem))
    return result, time.perf_counter() - start


def check(cfg: ExperimentConfig, compare: dict) -> None:
    """ValueError (naming the field) for a config or compare this procedure cannot use, before
    anything compiles: both methods' step sizes, a D of the config's task's shape."""
    for name in ("pgsd", "exact"):
        if name not in cfg.method or cfg.method[name].alpha is None:
            raise ValueError(f"method.{name}: expected a [method.{name}] table with a step size")
    for key in ("D", "kappa_cost", "eps_window"):
        if key not in compare:
            raise ValueError(f"--compare: compare.npz has no {key!r}; rerun `pgsd compare`")


def run(cfg: ExperimentConfig, compare: dict, scales=(0.5, 1.0, 2.0), progress_fn=None):
    """Learn with PGSD, the exact gradient and exact_QoverD at PGSD's step size times each of
    ``scales``. compare: the arrays of a ``pgsd compare`` on this config (D (n,), kappa_cost,
    eps_window (seeds, windows)). ``progress_fn(name, seconds)`` after each run.

    Returns (results, summary): results {RUN_cost (seeds, T) with diverged seeds NaN,
    RUN_diverged (seeds,)}; summary {"runs": {RUN: {alpha, mean_cost_all_steps (mean, lo, hi),
    mean_cost_last_steps (mean, lo, hi), diverged}}, "last_steps", "kappa_D_cost_rows",
    "eps_cost_rows_run" (the largest window epsilon), "eps_cost_rows_median_window",
    "ratio_pgsd_to_exact" (of the means over all steps)}."""
    check(cfg, compare)
    scales = check_scales(scales)
    problem = experiment.build_problem(cfg)
    D = theorem1.check_D(compare["D"], problem.task.n, "--compare: D")
    keys = experiment.seed_keys(cfg)
    last = min(cfg.steps, experiment.eval_steps(cfg))
    pgsd = cfg.method["pgsd"]
    results, summary = {}, {}

    def record(name, alpha, result, wall):
        cost, diverged = stats.without_diverged(result.cost, result.diverged)
        results[f"{name}_cost"], results[f"{name}_diverged"] = cost, diverged
        summary[name] = {
            "alpha": float(alpha),
            "mean_cost_all_steps": stats.mean_ci_floats(cost.mean(axis=1)),
            "mean_cost_last_steps": stats.mean_ci_floats(cost[:, -last:].mean(axis=1)),
            "diverged": int(diverged.sum()),
            "wall_s": round(wall, 2),
        }
        if progress_fn:
            progress_fn(name, wall)

    for name in ("pgsd", "exact"):
        result, wall = experiment.learn(problem, cfg.method[name], keys, cfg.steps)
        record(name, cfg.method[name].alpha, result, wall)
    estimator = theorem1.scaled_cost_exact(D, **cfg.method["exact"].options)
    for scale in scales:
        alpha = pgsd.alpha * scale
        _, optimizer = dataclasses.replace(pgsd, alpha=alpha).make()
        result, wall = learn_with(
            problem, estimator, optimizer, keys, cfg.steps, cfg.method["exact"].seed_batch
        )
        record(run_name(alpha), alpha, result, wall)
    eps = np.asarray(compare["eps_window"], np.float64)
    out = {
        "runs": summary,
        "last_steps": last,
        "kappa_D_cost_rows": float(compare["kappa_cost"]),
        "eps_cost_rows_run": float(np.nanmax(eps)),
        "eps_cost_rows_median_window": float(np.nanmedian(eps)),
        "ratio_pgsd_to_exact": summary["pgsd"]["mean_cost_all_steps"][0]
        / summary["exact"]["mean_cost_all_steps"][0],
        "D": D.tolist(),
    }
    return results, out


def report(summary: dict, header: str) -> str:
    """The summary as Markdown: a table of the runs and PGSD / exact beside kappa(D)."""
    last = summary["last_steps"]
    lines = [
        header,
        "",
        f"kappa(D) on the cost rows {summary['kappa_D_cost_rows']:.2f}; epsilon (cost rows) max "
        f"{summary['eps_cost_rows_run']:.2f}, median window "
        f"{summary['eps_cost_rows_median_window']:.2f}",
        "",
        f"| run | alpha | mean J_Q over all steps [95% CI] | over the last {last} | diverged |",
        "|---|---|---|---|---|",
    ]
    for name, s in summary["runs"].items():
        a, b = s["mean_cost_all_steps"], s["mean_cost_last_steps"]
        lines.append(
            f"| {name} | {s['alpha']:g} | {a[0]:.3e} [{a[1]:.3e}, {a[2]:.3e}] | "
            f"{b[0]:.3e} [{b[1]:.3e}, {b[2]:.3e}] | {s['diverged']} |"
        )
    lines += [
        "",
        f"PGSD / exact = {summary['ratio_pgsd_to_exact']:.2f}, against the bound's "
        f"kappa(D) = {summary['kappa_D_cost_rows']:.2f} (+ O(epsilon)).",
    ]
    return "\n".join(lines) + "\n"
