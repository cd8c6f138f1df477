"""Systems that differ across seeds: each seed learns on its own draw of the task's parameters.

    ranges = {"body_mass": (0.8, 1.25), "body_inertia": (0.8, 1.25)}
    factors = draw(keys, ranges)                     # {field: (seeds,)}, factor ~ U(lo, hi)
    result = learn(problem, method, keys, steps, factors)

Seed i's system is the task's params with each field times its own factor
(:func:`pgsd_jax.core.mjx_model.scaled`: an MJX model's field, or a field of a non-MJX task's
params); the problem's ``model_params`` keep the nominal params. So the ``model`` estimator
differentiates the *nominal* model while the system it learns on is the seed's own, the exact
gradient (which reads ``params``) differentiates each seed's true system, and PGSD needs
neither. The params pytree is traced, so the seeds' systems are one vmap. The draws come from
each seed's key (``fold_in(key, 1)``, independent of the learner's own use of the key), so
every method meets the same systems on the same seeds.

``run(cfg, ranges, names)`` is ``pgsd varied-systems``: each method of ``names`` learns on the
seeds' systems with the config's step sizes (``model`` borrows [method.exact]'s when it has no
table), and the initial policy runs on the same systems for the cost it starts from.
"""

from __future__ import annotations

import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

from pgsd_jax import stats
from pgsd_jax.core import mjx_model
from pgsd_jax.core.problem import Problem
from pgsd_jax.experiments import experiment
from pgsd_jax.experiments.config import MethodConfig
from pgsd_jax.learning import evaluation
from pgsd_jax.learning.learn import make_learner
from pgsd_jax.learning.seeds import over_seeds

WHAT = "systems"


def check_ranges(problem: Problem, ranges: dict) -> dict:
    """{field: (lo, hi)} with 0 <= lo <= hi, finite, every field scalable
    (:func:`~pgsd_jax.core.mjx_model.check_scale`); ValueError naming ``systems.FIELD``."""
    if not isinstance(ranges, dict) or not ranges:
        raise ValueError(f"{WHAT}: expected a table {{field = [lo, hi]}}, got {ranges!r}")
    out = {}
    for name, pair in ranges.items():
        try:
            lo, hi = (float(v) for v in pair)
        except (TypeError, ValueError):
            raise ValueError(f"{WHAT}.{name}: expected [lo, hi], got {pair!r}") from None
        if not (np.isfinite(lo) and np.isfinite(hi) and 0 <= lo <= hi):
            raise ValueError(f"{WHAT}.{name}: expected finite 0 <= lo <= hi, got {pair!r}")
        out[name] = (lo, hi)
    mjx_model.check_scale(problem.params, {k: 1.0 for k in out}, WHAT)
    return out


def draw(keys, ranges: dict) -> dict:
    """{field: (seeds,) factors}: factor_i ~ U(lo, hi) from ``fold_in(keys[i], 1)``, one
    independent draw per field (fields in sorted order)."""
    sub = jax.vmap(lambda k: jax.random.fold_in(k, 1))(keys)
    out = {}
    for j, name in enumerate(sorted(ranges)):
        lo, hi = ranges[name]
        u = jax.vmap(lambda k, j=j: jax.random.uniform(jax.random.fold_in(k, j)))(sub)
        out[name] = lo + (hi - lo) * u
    return out


def seed_problem(problem: Problem, factors: dict) -> Problem:
    """One seed's problem: params scaled by its factors ({field: ()}), the nominal params kept
    as ``model_params``."""
    nominal = problem.params if problem.model_params is None else problem.model_params
    return problem.replace(
        params=mjx_model.scaled(problem.params, factors, WHAT), model_params=nominal
    )


def learn(problem: Problem, method: MethodConfig, keys, steps: int, factors: dict):
    """Run ``method`` on every seed's own system. keys: (seeds, 2); factors: {field: (seeds,)}.
    Returns the learner's Result (numpy, leading seed axis)."""
    estimator, optimizer = method.make()
    learner = make_learner(estimator, optimizer, steps // problem.H)

    def one(seed, problem):  # seed: (key, {field: factor}) of one seed
        key, f = seed
        return learner.run(key, seed_problem(problem, f))

    run = jax.jit(over_seeds(one, method.seed_batch))
    factors = {k: jnp.asarray(v) for k, v in factors.items()}
    return jax.device_get(run((keys, factors), problem))


DEFAULT_RANGES = {"body_mass": (0.8, 1.25), "body_inertia": (0.8, 1.25)}
"""What ``pgsd varied-systems`` varies by default: every body's mass and inertia (MJX tasks)."""


def parse_ranges(items) -> dict:
    """['body_mass=0.8,1.25', ...] -> {'body_mass': (0.8, 1.25), ...}; ValueError naming --vary
    for an item that is not FIELD=LO,HI (the ranges themselves: :func:`check_ranges`)."""
    out = {}
    for item in items:
        name, sep, text = item.partition("=")
        try:
            lo, hi = (float(v) for v in text.split(","))
        except ValueError:
            lo = None
        if not sep or not name.strip() or lo is None:
            raise ValueError(
                f"--vary: expected FIELD=LO,HI (e.g. body_mass=0.8,1.25), got {item!r}"
            )
        out[name.strip()] = (lo, hi)
    return out


def method_for(cfg, name: str) -> MethodConfig:
    """The config's [method.NAME]; for ``model`` without a table of its own, [method.exact]'s
    step size (the nominal model's gradient has the exact gradient's scale). ValueError naming
    --methods otherwise."""
    if name in cfg.method:
        return cfg.method[name]
    if name == "model" and "exact" in cfg.method:
        return dataclasses.replace(cfg.method["exact"], name="model", options={})
    raise ValueError(
        f"--methods: no [method.{name}] table in the config; expected some of {sorted(cfg.method)}"
        + (" (model borrows [method.exact]'s)" if name == "model" else "")
    )


def start_costs(problem: Problem, keys, factors: dict, steps: int) -> np.ndarray:
    """(seeds,) the initial policy's mean one-step cost over ``steps`` steps, each seed on its
    own system (factors {field: (seeds,)}) from its own key (as :func:`learn`'s seeds start)."""
    theta0 = jax.tree.map(lambda a: a[None], problem.theta0)

    def one(key, f):
        cost, _ = evaluation.evaluate_steps(seed_problem(problem, f), theta0, key[None], steps)
        return cost[0].mean()

    factors = {k: jnp.asarray(v) for k, v in factors.items()}
    return np.asarray(jax.jit(jax.vmap(one))(keys, factors))


def row(final, wall: float | None = None, alpha: float | None = None) -> dict:
    """A method's final costs (seeds,) (NaN: diverged) as {mean_ci: (mean, lo, hi), sd, min,
    max (over the seeds that did not diverge), diverged, alpha, wall_s}."""
    final = np.asarray(final, np.float64)
    ok = final[np.isfinite(final)]
    spread = (float(np.std(ok)), float(ok.min()), float(ok.max())) if ok.size else (np.nan,) * 3
    return {
        "mean_ci": stats.mean_ci_floats(ok) if ok.size else (np.nan,) * 3,
        "sd": spread[0],
        "min": spread[1],
        "max": spread[2],
        "diverged": int(np.sum(~np.isfinite(final))),
        "alpha": alpha,
        "wall_s": None if wall is None else round(wall, 2),
    }


def run(cfg, ranges: dict, names, progress_fn=None) -> dict:
    """Every method of ``names`` on every seed's own system (factors ~ U(lo, hi) per field of
    ``ranges``), and the initial policy on the same systems. A seed's final cost: its mean
    one-step cost over the last pass (one evaluation pass, at most the run), NaN if it
    diverged. ``progress_fn(name, seconds)`` after each method.

    Returns {"methods": [name], "final": {name: (seeds,)}, "rows": {name or "PD start": row},
    "pd": (seeds,), "factors": {field: (seeds,)}, "ranges", "last"}."""
    problem = experiment.build_problem(cfg)
    ranges = check_ranges(problem, ranges)
    methods = {name: method_for(cfg, name) for name in names}
    keys = experiment.seed_keys(cfg)
    factors = draw(keys, ranges)
    last = min(cfg.steps, experiment.eval_steps(cfg))
    finals, rows = {}, {}
    for name, method in methods.items():
        start = time.perf_counter()
        res = learn(problem, method, keys, cfg.steps, factors)
        cost, _ = stats.without_diverged(res.cost, res.diverged)
        finals[name] = cost[:, -last:].mean(axis=1)
        wall = time.perf_counter() - start
        rows[name] = row(finals[name], wall, method.alpha)
        if progress_fn:
            progress_fn(name, wall)
    pd = start_costs(problem, keys, factors, last)
    rows["PD start"] = row(pd)
    return {
        "methods": list(methods),
        "final": finals,
        "rows": rows,
        "pd": pd,
        "factors": {k: np.asarray(v) for k, v in factors.items()},
        "ranges": ranges,
        "last": last,
    }
