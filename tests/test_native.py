"""Native MuJoCo C through the trace API learns like the MJX learner: same seeds, same noise."""

from __future__ import annotations

import jax
import numpy as np
import optax
import pytest

from pgsd_jax import estimators, stats
from pgsd_jax.learn import make_learner
from pgsd_jax.native import native_model, run_native_seeds


@pytest.mark.slow
def test_native_arm_learns_like_the_mjx_arm(arm_problem):
    seeds, n_updates, alpha = 4, 60, 10.0  # 300 steps: the first 60 updates of configs/arm.toml
    keys = jax.random.split(jax.random.PRNGKey(0), seeds)
    learner = make_learner(estimators.make("pgsd"), optax.sgd(alpha), n_updates)
    mjx = jax.jit(jax.vmap(learner.run, in_axes=(0, None)))(keys, arm_problem)
    native = run_native_seeds(arm_problem, "arm", keys, n_updates, optax.sgd(alpha))
    assert not np.any(mjx.diverged) and not np.any(native["diverged"])
    c_mjx, c_nat = np.asarray(mjx.cost, np.float64), native["cost"]
    # Same noise and physics that agree to ~1e-6: each seed's curve matches step by step.
    np.testing.assert_allclose(c_nat, c_mjx, rtol=5e-3, atol=1e-8)
    moved = np.abs(np.asarray(mjx.theta) - np.asarray(arm_problem.theta0)).max()
    assert moved > 0.05  # learning happened, so matching parameters is not trivial
    np.testing.assert_allclose(native["theta"], mjx.theta, atol=2e-3 * moved)
    # And the curves lie within each other's 95% CIs in every 50-step bin.
    for a, b in ((c_nat, c_mjx), (c_mjx, c_nat)):
        mean, _, _ = stats.mean_ci(stats.binned(a, 50))
        _, lo, hi = stats.mean_ci(stats.binned(b, 50))
        assert np.all((lo <= mean) & (mean <= hi))


def test_a_task_without_a_native_model_is_refused():
    with pytest.raises(ValueError, match="'linear' has no native MuJoCo model"):
        native_model("linear")
    with pytest.raises(ValueError, match="unknown task 'nope'"):
        native_model("nope")
