"""``pgsd native-vs-mjx``: PGSD on native MuJoCo C (a Python loop around ``mj_step`` through the
trace API, :func:`pgsd_jax.interop.native.run_native_seeds`) against the jitted learner on the
config's JAX backend (MJX, or the arm written in JAX): the same seeds, the same control noise,
the config's [method.pgsd] step size.

Agreement, from the saved arrays (:func:`agreement`): per bin of ``bin`` steps, whether each
curve's seed mean lies inside the other's 95% CI (:func:`pgsd_jax.stats.inside_ci`); per step
and seed the relative difference |c_a - c_b| / max(|c_a|, 1e-12) of the one-step costs (median
and max over steps and seeds that did not diverge); the largest difference of the final theta;
and each side's mean cost over its last ``min(500, T)`` steps with its 95% CI.
"""

from __future__ import annotations

import jax
import numpy as np

from pgsd_jax import stats
from pgsd_jax.experiments import experiment
from pgsd_jax.experiments.config import ExperimentConfig
from pgsd_jax.experiments.results import theta_arrays, theta_from_arrays
from pgsd_jax.experiments.tasks import native_model
from pgsd_jax.interop.native import run_native_seeds

NATIVE = "native"
LAST = 500
"""Steps of the tail whose mean cost each side reports (fewer on a shorter run)."""


def jitted_side(cfg: ExperimentConfig) -> str:
    """The name of the jitted learner's side: the config's env.backend ("mjx", "jax"; "mjx"
    for a task without one). ValueError for env.backend = "native" (both sides would be native
    MuJoCo)."""
    backend = str(getattr(cfg.env, "backend", "mjx"))
    if backend == NATIVE:
        raise ValueError(
            "env.backend: expected the jitted learner's JAX backend (mjx, or jax for the arm) "
            "to compare native MuJoCo against, got 'native'"
        )
    return backend


def check(cfg: ExperimentConfig, bin: int) -> str:
    """ValueError naming the field, before anything compiles; returns :func:`jitted_side`."""
    side = jitted_side(cfg)
    if "pgsd" not in cfg.method or cfg.method["pgsd"].alpha is None:
        raise ValueError("method.pgsd: expected a [method.pgsd] table with a step size")
    if isinstance(bin, bool) or not isinstance(bin, int) or not 1 <= bin <= cfg.steps:
        raise ValueError(f"--bin: expected 1..{cfg.steps} steps per bin (the run), got {bin!r}")
    native_model(cfg.task, cfg.env)  # a task with no native model: ValueError naming task
    return side


def run(cfg: ExperimentConfig) -> tuple[dict, dict]:
    """Learn with PGSD on both sides. Returns (results, info): results as ``pgsd run`` lays
    them out, SIDE_cost (seeds, T), SIDE_theta (seeds, k, m; a pytree's leaves as SIDE_theta.PATH),
    SIDE_diverged (seeds,) for the jitted side
    (:func:`jitted_side`) and ``native``, and native_seconds (seeds,); info {"sides": (jitted,
    native), "alpha", "jitted_wall_s" (compiling included), "native_wall_s" (all seeds)}."""
    side = jitted_side(cfg)
    problem = experiment.build_problem(cfg)
    keys = experiment.seed_keys(cfg)
    method = cfg.method["pgsd"]
    jitted, wall = experiment.learn(problem, method, keys, cfg.steps)
    _, optimizer = method.make()
    native = run_native_seeds(
        problem, native_model(cfg.task, cfg.env), keys, cfg.steps // problem.H, optimizer
    )
    results = {
        f"{side}_cost": np.asarray(jitted.cost),
        **theta_arrays(f"{side}_theta", jitted.theta),
        f"{side}_diverged": np.asarray(jitted.diverged),
        f"{NATIVE}_cost": native["cost"],
        **theta_arrays(f"{NATIVE}_theta", native["theta"]),
        f"{NATIVE}_diverged": native["diverged"],
        f"{NATIVE}_seconds": native["seconds"],
    }
    info = {
        "sides": (side, NATIVE),
        "alpha": method.alpha,
        "jitted_wall_s": round(wall, 2),
        "native_wall_s": round(float(np.sum(native["seconds"])), 2),
    }
    return results, info


def agreement(results: dict, bin: int, sides=("mjx", NATIVE)) -> dict:
    """How well the two curves of ``results`` agree (see the module docstring); diverged seeds
    are left out. Returns {"a_in_b_ci": [bins inside, bins], "b_in_a_ci": [...],
    "median_rel_diff_per_step", "max_rel_diff_per_step", "max_abs_diff_theta",
    "last_steps", "mean_cost_last": {side: (mean, lo, hi)}, "diverged": {side: int}}
    with a, b = ``sides``."""
    a_name, b_name = sides
    a, _ = stats.masked_cost(results, a_name)
    b, _ = stats.masked_cost(results, b_name)
    out = {}
    for key, x, y in (("a_in_b_ci", a, b), ("b_in_a_ci", b, a)):
        inside = stats.inside_ci(x, y, bin)
        out[key] = [int(inside.sum()), int(inside.size)]
    with np.errstate(invalid="ignore"):
        rel = np.abs(a - b) / np.maximum(np.abs(a), 1e-12)
    out["median_rel_diff_per_step"] = float(np.nanmedian(rel))
    out["max_rel_diff_per_step"] = float(np.nanmax(rel))
    diff = jax.tree.map(
        lambda x, y: float(np.abs(np.asarray(x) - np.asarray(y)).max()),
        theta_from_arrays(results, f"{a_name}_theta"),
        theta_from_arrays(results, f"{b_name}_theta"),
    )
    out["max_abs_diff_theta"] = max(jax.tree.leaves(diff))  # over every leaf of a pytree
    last = min(LAST, a.shape[1])
    out["last_steps"] = last
    out["mean_cost_last"] = {
        name: stats.mean_ci_floats(x[:, -last:].mean(axis=1))
        for name, x in zip(sides, (a, b), strict=True)
    }
    out["diverged"] = {name: int(np.sum(results[f"{name}_diverged"])) for name in sides}
    return out
