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
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from pgsd_jax.core import mjx_model
from pgsd_jax.core.problem import Problem
from pgsd_jax.experiments.config import MethodConfig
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
