"""The exact estimator is (1/H) dJ/dtheta: checked against central finite differences in float64."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pgsd_jax.estimators.exact import exact_gradient
from pgsd_jax.rollout import replay_cost, rollout


def fd_gradient(problem, theta, trace, h=1e-6):
    """(1/H) dJ/dtheta by central differences of the replayed window (same noise), float64."""
    J = jax.jit(replay_cost)
    g = np.zeros(theta.shape)
    for idx in np.ndindex(*theta.shape):
        e = jnp.zeros(theta.shape, theta.dtype).at[idx].set(h)
        g[idx] = (J(problem, theta + e, trace) - J(problem, theta - e, trace)) / (2 * h)
    return g / problem.H


def _check(problem, steps_before: int, key: int):
    theta = problem.theta0 + 0.2 * jax.random.normal(
        jax.random.PRNGKey(key), problem.theta0.shape, problem.theta0.dtype
    )
    x0 = problem.task.init(problem.params, None)
    m = problem.task.m
    zero = jnp.zeros(m, theta.dtype)
    trace, x = rollout(
        problem, theta, x0, jnp.int32(0), zero, jax.random.PRNGKey(key + 1), steps_before
    )
    trace, _ = rollout(
        problem,
        theta,
        x,
        jnp.int32(steps_before),
        trace.u[-1],
        jax.random.PRNGKey(key + 2),
        problem.H,
    )
    assert trace.s.dtype == jnp.float64
    g = np.asarray(jax.jit(exact_gradient)(problem, theta, trace))
    fd = fd_gradient(problem, theta, trace)
    np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-9 * np.abs(fd).max())
    assert np.abs(fd).max() > 0


def test_exact_gradient_matches_finite_differences_on_the_linear_system():
    import envs.linear as linear

    with jax.enable_x64(True):
        problem = linear.build(linear.Config())
        # A control cost makes the closed-loop control terms (d u_tau / d u_t) matter too.
        problem = problem.replace(
            cost_params={"Q": jnp.array([1.0, 2.0]), "R": jnp.array([0.3, 0.1])}
        )
        _check(problem, steps_before=13, key=0)


@pytest.mark.slow
def test_exact_gradient_matches_finite_differences_through_the_mjx_arm():
    import envs.arm as arm

    with jax.enable_x64(True):
        problem = arm.build(arm.Config())
        assert problem.params.model.body_mass.dtype == jnp.float64
        problem = problem.replace(
            cost_params={"Q": jnp.array([1.0, 1.0, 0.1, 0.1]), "R": jnp.array([1e-3, 1e-3])}
        )
        _check(problem, steps_before=37, key=4)
