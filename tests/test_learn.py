"""The online learner: determinism, jit = no jit, vmap = a loop over seeds, divergence, masks."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from pgsd_jax import estimators
from pgsd_jax.learn import make_learner


@pytest.fixture(scope="module")
def pgsd_run(linear_problem):
    learner = make_learner(estimators.make("pgsd"), optax.sgd(0.05), n_updates=40)
    return learner, jax.jit(jax.vmap(learner.run, in_axes=(0, None)))


def test_same_key_gives_bit_identical_results(pgsd_run, linear_problem):
    _, run = pgsd_run
    keys = jax.random.split(jax.random.PRNGKey(0), 4)
    a, b = run(keys, linear_problem), run(keys, linear_problem)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(x, y)
    other = run(jax.random.split(jax.random.PRNGKey(1), 4), linear_problem)
    assert not np.array_equal(a.cost, other.cost), "a different key must give different noise"


def test_vmapped_learner_equals_a_loop_over_seeds(pgsd_run, linear_problem):
    learner, run = pgsd_run
    keys = jax.random.split(jax.random.PRNGKey(2), 3)
    batched = run(keys, linear_problem)
    single = jax.jit(learner.run)
    for i, key in enumerate(keys):
        one = single(key, linear_problem)
        np.testing.assert_allclose(batched.cost[i], one.cost, rtol=1e-5, atol=1e-7)
        np.testing.assert_allclose(batched.theta[i], one.theta, rtol=1e-5, atol=1e-7)


def test_jit_and_no_jit_agree(linear_problem):
    learner = make_learner(estimators.make("pgsd"), optax.sgd(0.05), n_updates=6)
    key = jax.random.PRNGKey(3)
    jitted = jax.jit(learner.run)(key, linear_problem)
    with jax.disable_jit():
        eager = learner.run(key, linear_problem)
    np.testing.assert_allclose(jitted.cost, eager.cost, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(jitted.theta, eager.theta, rtol=1e-5, atol=1e-7)


def test_learning_lowers_the_cost_on_the_linear_system(pgsd_run, linear_problem):
    _, run = pgsd_run
    result = run(jax.random.split(jax.random.PRNGKey(4), 8), linear_problem)
    cost = np.asarray(result.cost)
    first, last = cost[:, :25].mean(), cost[:, -25:].mean()
    assert not result.diverged.any()
    assert last < 0.5 * first, (first, last)


def test_diverged_seeds_are_flagged_frozen_and_never_nan_in_theta(linear_problem):
    # A step size far too large makes the closed loop explode within a few updates.
    learner = make_learner(estimators.make("pgsd"), optax.sgd(200.0), n_updates=30)
    result = jax.jit(jax.vmap(learner.run, in_axes=(0, None)))(
        jax.random.split(jax.random.PRNGKey(5), 4), linear_problem
    )
    assert result.diverged.all()
    H = linear_problem.H
    for i in range(4):
        step = int(result.diverged_step[i])
        cost = np.asarray(result.cost[i])
        assert step > 0 and step % H == 0  # the first windows ran, then it blew up
        assert np.all(np.isfinite(cost[:step])) and np.all(np.isnan(cost[step:]))
        assert np.all(cost[:step] <= float(linear_problem.diverge_cost))
        assert np.all(np.isfinite(result.theta[i]))
        # Frozen: the parameters stop changing at the update that diverged.
        hist = np.asarray(result.theta_hist[i])
        np.testing.assert_array_equal(
            hist[step // H :], np.broadcast_to(hist[-1], hist[step // H :].shape)
        )


def test_masked_parameters_stay_exactly_zero(linear_problem):
    mask = np.ones(linear_problem.theta0.shape, np.float32)
    mask[0, 1] = mask[3, 0] = mask[-1, :] = 0
    problem = linear_problem.replace(mask=jnp.asarray(mask), theta0=linear_problem.theta0 * mask)
    learner = make_learner(estimators.make("pgsd"), optax.sgd(0.05), n_updates=20)
    result = jax.jit(learner.run)(jax.random.PRNGKey(6), problem)
    hist = np.asarray(result.theta_hist)
    assert np.all(hist[:, mask == 0] == 0.0)
    assert np.all(np.abs(hist[-1][mask == 1] - np.asarray(problem.theta0)[mask == 1]).max() > 0)
