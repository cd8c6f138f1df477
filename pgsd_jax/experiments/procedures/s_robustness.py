"""``pgsd s-robustness``: how much PGSD depends on getting S right, on a config's task.

The variants of the config's S (:func:`pgsd_jax.analysis.robustness.s_variants`: every entry of
the cost rows changed alone, and k entries at once ``draws`` times per k) all learn in one
compiled call (:func:`~pgsd_jax.analysis.robustness.learn_with_each_s`) with the config's
``[method.NAME]`` step size, on the config's seeds. A seed's final cost is its mean one-step cost
over the last ``last`` steps (one evaluation pass, at most the run); the initial policy's cost
is one pass of theta0 from the same seeds' starts and noise.
"""

from __future__ import annotations

import time

import jax
import numpy as np

from pgsd_jax import files
from pgsd_jax.analysis import robustness, theorem1
from pgsd_jax.experiments import experiment
from pgsd_jax.experiments.config import ExperimentConfig
from pgsd_jax.learning import evaluation


def check(cfg: ExperimentConfig, method: str, draws) -> None:
    """ValueError naming the flag, before anything compiles."""
    if method not in cfg.method or cfg.method[method].alpha is None:
        raise ValueError(
            f"--method: expected a method with a [method.NAME] step size in the config, one of "
            f"{sorted(k for k, m in cfg.method.items() if m.alpha is not None)}, got {method!r}"
        )
    if isinstance(draws, bool) or not isinstance(draws, int) or draws < 0:
        raise ValueError(f"--draws: expected a number of random variants per k >= 0, got {draws!r}")


def run(cfg: ExperimentConfig, method: str = "pgsd", draws: int = 5) -> dict:
    """Learn with every variant of S. Returns the arrays of s_robustness.npz: final (V, seeds)
    (NaN where diverged), diverged (V, seeds), S_stack (V, n, m), kind (V,) str ("original",
    "flip", "zero", "add", "random"), n_wrong (V,), entry (V,) str, and the scalars last, steps,
    task, n_cells (entries of the cost rows), pd_cost (the initial policy's mean cost), wall_s."""
    check(cfg, method, draws)
    problem = experiment.build_problem(cfg)
    rows = theorem1.cost_rows(problem)
    S_stack, kind, n_wrong, entry = robustness.s_variants(
        problem.S, rows, jax.random.PRNGKey(cfg.seed), draws
    )
    last = min(cfg.steps, experiment.eval_steps(cfg))
    estimator, optimizer = cfg.method[method].make()
    keys = experiment.seed_keys(cfg)
    start = time.perf_counter()
    final, diverged = robustness.learn_with_each_s(
        problem, estimator, optimizer, keys, S_stack, cfg.steps, last
    )
    wall = time.perf_counter() - start
    theta0 = jax.tree.map(lambda a: np.broadcast_to(a, (cfg.seeds,) + a.shape), problem.theta0)
    pd_cost, _ = evaluation.evaluate(problem, theta0, keys, last)
    return {
        "final": final,
        "diverged": diverged,
        "S_stack": S_stack,
        "kind": kind,
        "n_wrong": n_wrong,
        "entry": entry,
        "last": last,
        "steps": cfg.steps,
        "task": cfg.task,
        "method": method,
        "n_cells": int(rows.sum() * problem.task.m),
        "pd_cost": float(np.mean(pd_cost)),
        "wall_s": wall,
    }


def record(arrays: dict, summary: dict) -> dict:
    """The JSON record's numbers: the task's S (mean, lo, hi) over seeds; each one-at-a-time
    variant's entry, kind, mean final cost over the seeds that did not diverge and diverged
    seeds; per number of wrong entries k, the median over the random variants of their mean
    final cost and the fraction of their seeds diverged. NaN (every seed diverged) as None."""
    kind, entry, diverged = arrays["kind"], arrays["entry"], arrays["diverged"]
    single = [
        {
            "entry": str(entry[i]),
            "kind": str(kind[i]),
            "final_mean": float(summary["per_variant"][i]),
            "diverged": int(diverged[i].sum()),
        }
        for i in np.flatnonzero((kind != "random") & (kind != "original"))
    ]
    random = [
        {"n_wrong": int(k), "median_final": float(m), "diverged_fraction": float(d)}
        for k, m, d in zip(
            summary["n_wrong"], summary["random_median"], summary["random_diverged"], strict=True
        )
        if np.isfinite(d)
    ]
    return files.json_safe(
        {
            "task": str(arrays["task"]),
            "method": str(arrays["method"]),
            "seeds": int(diverged.shape[1]),
            "steps": int(arrays["steps"]),
            "last_steps": int(arrays["last"]),
            "variants": int(len(kind)),
            "n_cells": int(arrays["n_cells"]),
            "pd_cost": float(arrays["pd_cost"]),
            "original": {
                "final_mean_ci": list(summary["original"]),
                "diverged": int(diverged[0].sum()),
            },
            "one_at_a_time": single,
            "random": random,
            "wall_s": round(float(arrays["wall_s"]), 2),
        }
    )
