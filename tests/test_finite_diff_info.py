"""Finite differences with common random numbers equal the exact gradient on a smooth system,
and a task's per-update ``info`` record reaches the learner's log and results.npz."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

import pgsd_jax.envs.linear as linear
from pgsd_jax import estimators
from pgsd_jax.core.rollout import rollout
from pgsd_jax.estimators.exact import exact_gradient
from pgsd_jax.learning.learn import make_learner


@pytest.mark.parametrize("space", ["coordinate", "control"])
def test_finite_differences_equal_the_exact_gradient_on_the_linear_system(space):
    with jax.enable_x64(True):
        problem = linear.build(linear.Config())
        theta = problem.theta0 + 0.1
        x0 = problem.task.init(problem.params, None)
        zero = jnp.zeros(problem.task.m)
        roll = jax.jit(rollout, static_argnums=6)
        trace, _ = roll(problem, theta, x0, jnp.int32(3), zero, jax.random.PRNGKey(0), problem.H)
        exact = np.asarray(
            jax.jit(exact_gradient, static_argnums=3)(problem, theta, trace, "replay")
        )
        est = estimators.make("finite_diff", sigma=1e-5, directions=space)
        fd = np.asarray(jax.jit(est.gradient)(problem, theta, trace, None))
        assert np.abs(exact).max() > 1e-3
        np.testing.assert_allclose(fd, exact, rtol=1e-6, atol=1e-9)


def test_finite_diff_options_are_checked():
    with pytest.raises(ValueError, match="method.finite_diff.directions"):
        estimators.make("finite_diff", directions="both")
    with pytest.raises(ValueError, match="method.finite_diff.sigma"):
        estimators.make("finite_diff", sigma=0.0)


def test_task_info_is_logged_per_update_and_absent_when_the_task_has_none(linear_problem):
    task = linear_problem.task._replace(info=lambda params, x: {"x": x, "norm": jnp.sum(x**2)})
    problem = linear_problem.replace(task=task)
    learner = make_learner(estimators.make("pgsd"), optax.sgd(0.05), n_updates=7)
    result = jax.jit(jax.vmap(learner.run, in_axes=(0, None)))(
        jax.random.split(jax.random.PRNGKey(0), 2), problem
    )
    x = np.asarray(result.info["x"])
    assert x.shape == (2, 7, task.n) and result.info["norm"].shape == (2, 7)
    # The record is the state after each update: the start of the next window, s = x here.
    np.testing.assert_allclose(x[:, :-1], np.asarray(result.s).reshape(2, 7, -1, task.n)[:, 1:, 0])
    np.testing.assert_allclose(result.info["norm"], np.sum(x**2, axis=-1), rtol=1e-6)
    plain = jax.jit(make_learner(estimators.make("pgsd"), optax.sgd(0.05), 3).run)(
        jax.random.PRNGKey(0), linear_problem
    )
    assert plain.info is None
