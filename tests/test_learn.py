"""The online learner: determinism, jit = no jit, vmap = a loop over seeds, divergence, masks."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from conftest import algorithm1_gradient

from pgsd_jax import estimators
from pgsd_jax.core.rollout import rollout, trace_costs
from pgsd_jax.learning.learn import init_state, make_learner, window_keys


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


@pytest.mark.slow
def test_jit_and_no_jit_agree(linear_problem):
    # Two updates: the second runs from the first's state and theta (eagerly: op by op, slow).
    learner = make_learner(estimators.make("pgsd"), optax.sgd(0.05), n_updates=2)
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


def test_diverged_seeds_are_flagged_at_the_bad_window_and_frozen_before_its_update(linear_problem):
    # A step size far too large makes the closed loop explode within a few updates.
    problem, alpha, n_updates = linear_problem, 200.0, 30
    learner = make_learner(estimators.make("pgsd"), optax.sgd(alpha), n_updates)
    keys = jax.random.split(jax.random.PRNGKey(5), 4)
    result = jax.jit(jax.vmap(learner.run, in_axes=(0, None)))(keys, problem)
    assert result.diverged.all()
    H, limit = problem.H, float(problem.diverge_cost)
    Q, R = (np.asarray(problem.cost_params[k], np.float64) for k in ("Q", "R"))
    roll = jax.jit(rollout, static_argnums=6)
    for i in range(4):
        # The run replayed without the learner's update: its key schedule and rollouts, Algorithm
        # 1 by hand in float64 and plain SGD, window by window until the first bad window (a
        # one-step cost above diverge_cost or not finite, or a non-finite theta after it).
        start = init_state(problem, optax.sgd(alpha), keys[i])
        x, u_prev, key = start.x, start.u_prev, start.key
        theta = np.asarray(problem.theta0, np.float64)
        costs = []
        for j in range(n_updates):
            key, k_roll, _ = window_keys(key)
            theta32 = jnp.asarray(theta, jnp.float32)
            trace, x = roll(problem, theta32, x, jnp.int32(j * H), u_prev, k_roll, H)
            c = np.asarray(trace_costs(problem, trace), np.float64)
            g = algorithm1_gradient(
                problem.S, lambda t: Q, lambda t: R, trace.s, trace.ref, trace.u, trace.phi, trace.t
            )
            theta_next = theta - alpha * g
            costs.append(c)
            fine = np.all(np.isfinite(c)) and np.all(c <= limit)
            if not (fine and np.isfinite(theta_next).all()):
                break
            theta, u_prev = theta_next, trace.u[-1]
        else:
            raise AssertionError(f"seed {i}: no bad window in the replay")
        bad = j  # the first bad window
        assert bad > 0, "the first windows ran, then it blew up"
        assert int(result.diverged_step[i]) == bad * H
        cost = np.asarray(result.cost[i])
        # The flagged window really had the bad cost; the windows before it were fine and are
        # the replay's.
        assert np.any(~np.isfinite(costs[bad]) | (costs[bad] > limit)), costs[bad]
        np.testing.assert_allclose(cost[: bad * H], np.concatenate(costs[:bad]), rtol=1e-4)
        assert np.all(cost[: bad * H] <= limit) and np.all(np.isnan(cost[bad * H :]))
        # Frozen at the theta before the bad update: exactly the learner's own theta after the
        # last good update, which is the replay's theta (and far from the update it refused).
        hist = np.asarray(result.theta_hist[i])
        np.testing.assert_array_equal(result.theta[i], hist[bad - 1])
        np.testing.assert_array_equal(hist[bad:], np.broadcast_to(hist[bad - 1], hist[bad:].shape))
        scale = np.abs(theta).max()
        np.testing.assert_allclose(result.theta[i], theta, rtol=1e-4, atol=1e-5 * scale)
        assert np.all(np.isfinite(result.theta[i]))
        assert not np.allclose(theta_next, theta, rtol=1e-2), "the refused update would move theta"


def test_masked_parameters_stay_exactly_zero(linear_problem):
    mask = np.ones(linear_problem.theta0.shape, np.float32)
    mask[0, 1] = mask[3, 0] = mask[-1, :] = 0
    problem = linear_problem.replace(mask=jnp.asarray(mask), theta0=linear_problem.theta0 * mask)
    learner = make_learner(estimators.make("pgsd"), optax.sgd(0.05), n_updates=20)
    result = jax.jit(learner.run)(jax.random.PRNGKey(6), problem)
    hist = np.asarray(result.theta_hist)
    assert np.all(hist[:, mask == 0] == 0.0)
    assert np.all(np.abs(hist[-1][mask == 1] - np.asarray(problem.theta0)[mask == 1]).max() > 0)
