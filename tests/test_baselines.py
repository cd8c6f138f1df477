"""REINFORCE (with and without resets) and finite differences: unbiased on Algorithm 1's scale.

On the linear system with open-loop features ("time"), J is exactly quadratic in theta, the
parameter noise and the control noise, so the expectation of each stochastic estimator equals
the exact gradient (no smoothing bias). Each test averages N estimates and checks every entry
against the exact g within z standard errors, z the Bonferroni-corrected normal quantile for a
family-wise false-alarm rate of 1e-3 over the k m entries; it also checks the bound is tight
(standard error under 5% of |g|), so an estimator off by a factor (a missing 1/H, a wrong
sigma power) cannot pass.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats as st

import pgsd_jax.envs.linear as linear
from pgsd_jax import estimators
from pgsd_jax.core.rollout import rollout, trace_costs
from pgsd_jax.estimators.exact import exact_gradient
from pgsd_jax.estimators.finite_diff import two_sided_costs
from pgsd_jax.experiments import config

FALSE_ALARM = 1e-3
# Compiled once per shape (eager, each of their many small ops would compile on its own).
_rollout = jax.jit(rollout, static_argnums=(6, 7))
_exact = jax.jit(exact_gradient, static_argnums=3)


def _setup(noise_std=0.05):
    problem = linear.build(linear.Config(features="time", noise_std=noise_std))
    problem = problem.replace(cost_params={"Q": jnp.array([1.0, 2.0]), "R": jnp.array([0.3, 0.1])})
    theta = problem.theta0 + 0.5 * jax.random.normal(
        jax.random.PRNGKey(0), problem.theta0.shape, problem.theta0.dtype
    )
    x0 = jnp.array([0.4, -0.3], theta.dtype)
    return problem, theta, x0


def _noise_free_gradient(problem, theta, x0, t0, u_prev):
    """The exact g of the window with no noise at all: E[J] differs from it by a constant."""
    quiet = problem.replace(noise_std=jnp.zeros_like(problem.noise_std))
    trace, _ = _rollout(quiet, theta, x0, t0, u_prev, jax.random.PRNGKey(9), problem.H)
    return np.asarray(_exact(quiet, theta, trace)), trace


def _check_unbiased(samples, expected):
    samples = np.asarray(samples, np.float64)
    mean = samples.mean(axis=0)
    se = samples.std(axis=0, ddof=1) / np.sqrt(samples.shape[0])
    z = st.norm.ppf(1 - FALSE_ALARM / (2 * expected.size))
    assert np.all(se < 0.05 * np.abs(expected).max()), (se, expected)
    assert np.all(np.abs(mean - expected) <= z * se), (mean, expected, se)


@pytest.mark.slow
def test_reinforce_with_resets_is_unbiased():
    with jax.enable_x64(True):
        problem, theta, x0 = _setup()
        t0, u_prev = jnp.int32(11), jnp.array([0.2, -0.1])
        g_star, trace = _noise_free_gradient(problem, theta, x0, t0, u_prev)
        est = estimators.make("reinforce", sigma=0.2, K=4)
        assert est.sigma == 0.0 and estimators.steps_per_update(est, problem) == 5 * problem.H
        # 5000 estimates: standard error 1.4% of |g| (measured), well inside the 5% asked.
        keys = jax.random.split(jax.random.PRNGKey(1), 5000)
        g = jax.jit(jax.vmap(lambda k: est.gradient(problem, theta, trace, k)))(keys)
        _check_unbiased(g, g_star)


@pytest.mark.slow
def test_reinforce_without_resets_is_unbiased_from_the_executed_noisy_window():
    with jax.enable_x64(True):
        problem, theta, x0 = _setup()
        t0, u_prev = jnp.int32(11), jnp.array([0.2, -0.1])
        g_star, _ = _noise_free_gradient(problem, theta, x0, t0, u_prev)
        for baseline in ("state", "none"):
            est = estimators.make("reinforce_noreset", sigma=0.2, baseline=baseline)
            assert est.sigma == 0.2 and estimators.steps_per_update(est, problem) == problem.H

            def one(k, est=est):
                trace, _ = rollout(problem, theta, x0, t0, u_prev, k, problem.H, est.sigma)
                return est.gradient(problem, theta, trace, k)

            # 200000 estimates: standard error 1.4% ("state") and 2.8% ("none") of |g|.
            keys = jax.random.split(jax.random.PRNGKey(2), 200_000)
            _check_unbiased(jax.jit(jax.vmap(one))(keys), g_star)


def test_state_baseline_lowers_the_variance():
    with jax.enable_x64(True):
        problem, theta, x0 = _setup()
        t0, u_prev = jnp.int32(11), jnp.zeros(2)
        var = {}
        for baseline in ("state", "none"):
            est = estimators.make("reinforce_noreset", sigma=0.2, baseline=baseline)

            def one(k, est=est):
                trace, _ = rollout(problem, theta, x0, t0, u_prev, k, problem.H, est.sigma)
                return est.gradient(problem, theta, trace, k)

            g = jax.jit(jax.vmap(one))(jax.random.split(jax.random.PRNGKey(3), 2000))
            var[baseline] = float(np.var(np.asarray(g), axis=0).sum())
        assert var["state"] < 0.5 * var["none"], var


def test_random_direction_finite_differences_are_unbiased_for_the_trace_noise():
    with jax.enable_x64(True):
        problem, theta, x0 = _setup()
        trace, _ = _rollout(
            problem, theta, x0, jnp.int32(4), jnp.zeros(2), jax.random.PRNGKey(5), problem.H
        )
        # The exact g of this window with its own noise: what PEGASUS differences estimate.
        g_trace = np.asarray(_exact(problem, theta, trace))
        est = estimators.make("finite_diff", sigma=0.05, K=3, directions="random")
        assert estimators.steps_per_update(est, problem) == 7 * problem.H
        keys = jax.random.split(jax.random.PRNGKey(6), 5000)  # standard error 1.4% of |g|
        g = jax.jit(jax.vmap(lambda k: est.gradient(problem, theta, trace, k)))(keys)
        _check_unbiased(g, g_trace)


def test_coordinate_finite_differences_equal_the_exact_gradient():
    with jax.enable_x64(True):
        problem, theta, x0 = _setup()
        trace, _ = _rollout(
            problem, theta, x0, jnp.int32(4), jnp.zeros(2), jax.random.PRNGKey(7), problem.H
        )
        est = estimators.make("finite_diff", sigma=1e-3)
        g = np.asarray(est.gradient(problem, theta, trace, jax.random.PRNGKey(0)))
        g_exact = np.asarray(_exact(problem, theta, trace))
        # J is quadratic in theta: central differences are exact up to rounding.
        np.testing.assert_allclose(g, g_exact, rtol=1e-8, atol=1e-12)
        k, m = problem.theta0.shape
        assert estimators.steps_per_update(est, problem) == (1 + 2 * k * m) * problem.H


def test_both_sides_of_a_difference_replay_the_trace_noise():
    problem, theta, x0 = _setup(noise_std=0.5)
    trace, _ = _rollout(
        problem, theta, x0, jnp.int32(4), jnp.zeros(2), jax.random.PRNGKey(8), problem.H
    )
    zero = jnp.zeros((3,) + theta.shape)
    plus, minus = two_sided_costs(problem, theta, trace, zero)
    np.testing.assert_array_equal(plus, minus)  # identical noise on both sides
    # ...and it is the executed window's own noise: the replay reproduces its cost.
    np.testing.assert_allclose(plus, float(jnp.sum(trace_costs(problem, trace))), rtol=1e-6)
    other = trace._replace(w=trace.w + 0.1)
    assert not np.allclose(two_sided_costs(problem, theta, other, zero)[0], plus)


def test_parameter_noise_respects_the_mask():
    problem, theta, x0 = _setup()
    mask = np.ones(problem.theta0.shape, np.float32)
    mask[1, 0] = 0
    problem = problem.replace(mask=jnp.asarray(mask))
    trace, _ = _rollout(
        problem, theta, x0, jnp.int32(0), jnp.zeros(2), jax.random.PRNGKey(1), 5, 0.3
    )
    assert np.all(np.asarray(trace.eps)[:, 1, 0] == 0) and np.all(np.asarray(trace.eps)[:, 0] != 0)


@pytest.mark.parametrize(
    "name, options, field",
    [
        ("reinforce", {"sigma": 0.0}, "method.reinforce.sigma"),
        ("reinforce", {"sigma": -0.1}, "method.reinforce.sigma"),
        ("reinforce", {"K": 1}, "method.reinforce.K"),
        ("reinforce", {"K": 2.5}, "method.reinforce.K"),
        ("reinforce_noreset", {"sigma": 0}, "method.reinforce_noreset.sigma"),
        ("reinforce_noreset", {"baseline": "mean"}, "method.reinforce_noreset.baseline"),
        ("finite_diff", {"sigma": 0.0}, "method.finite_diff.sigma"),
        ("finite_diff", {"K": 0}, "method.finite_diff.K"),
        ("finite_diff", {"directions": "spsa"}, "method.finite_diff.directions"),
    ],
)
def test_bad_estimator_options_name_the_field(name, options, field):
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        estimators.make(name, **options)
    raw = config.load_raw(config.default_config_path())
    raw["methods"] = [name]
    raw.setdefault("method", {})[name] = {"alpha": 1.0, **options}
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        config.from_dict(raw)
