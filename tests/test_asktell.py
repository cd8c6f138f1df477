"""The ask/tell loop outside JAX reproduces the jitted learner on the linear system (same noise),
and refuses calls out of order and non-finite states."""

from __future__ import annotations

import jax
import numpy as np
import optax
import pytest

import pgsd_jax.envs.linear as linear
from pgsd_jax import estimators
from pgsd_jax.interop.asktell import AskTell, learner_noise
from pgsd_jax.learning.learn import make_learner


def numpy_loop(problem, agent, key, n_updates):
    """The linear system stepped in NumPy, s' = A s + B (u + w), driven by act/observe."""
    A, B = np.asarray(problem.params.A, np.float64), np.asarray(problem.params.B, np.float64)
    k_init, w = learner_noise(problem, key, n_updates)
    w = np.asarray(w).reshape(-1, problem.task.m)
    s = np.asarray(problem.task.init(problem.params, k_init), np.float64)
    thetas, costs = [], []
    for t in range(n_updates * problem.H):
        u = agent.act(s, t)
        s = A @ s + B @ (u + w[t])
        out = agent.observe(s)
        if out is not None:
            thetas.append(np.asarray(out.theta))
            costs.append(np.asarray(out.costs))
    return np.stack(thetas), np.concatenate(costs)


@pytest.mark.parametrize("x64", [True, False])
def test_ask_tell_reproduces_the_jitted_learner(x64):
    n_updates, alpha = 40, 0.05
    with jax.enable_x64(x64):
        problem = linear.build(linear.Config())
        key = jax.random.PRNGKey(11)
        learner = make_learner(estimators.make("pgsd"), optax.sgd(alpha), n_updates)
        ref = jax.jit(learner.run)(key, problem)
        agent = AskTell.from_problem(problem, optax.sgd(alpha))
        thetas, costs = numpy_loop(problem, agent, key, n_updates)
    assert not bool(ref.diverged)
    # The parameters moved a lot (so agreement is not trivial) ...
    assert np.abs(thetas[-1] - np.asarray(problem.theta0)).max() > 0.1
    # ... and agree with the learner after every update: to rounding in float64; in float32 the
    # NumPy system (float64) and XLA (float32) round differently, by about 1e-6 per step.
    tol = dict(rtol=1e-9, atol=1e-12) if x64 else dict(rtol=2e-4, atol=2e-5)
    np.testing.assert_allclose(thetas, ref.theta_hist, **tol)
    np.testing.assert_allclose(costs, ref.cost, **tol)
    assert agent.updates == n_updates


def test_learner_noise_is_the_noise_the_learner_saw(linear_problem):
    # With theta fixed (alpha tiny) the learner's states are a linear function of its noise:
    # replaying them with learner_noise must give the same states.
    problem = linear_problem
    n_updates = 6
    learner = make_learner(estimators.make("pgsd"), optax.sgd(1e-30), n_updates)
    ref = jax.jit(learner.run)(jax.random.PRNGKey(5), problem)
    k_init, w = learner_noise(problem, jax.random.PRNGKey(5), n_updates)
    assert np.asarray(w).shape == (n_updates, problem.H, problem.task.m)
    theta = np.asarray(problem.theta0, np.float64)
    A, B = np.asarray(problem.params.A), np.asarray(problem.params.B)
    s = np.asarray(problem.task.init(problem.params, k_init), np.float64)
    states = []
    for t, w_t in enumerate(np.asarray(w).reshape(-1, problem.task.m)):
        states.append(s)
        phi = np.asarray(problem.task.features(problem.params, s, t))
        s = A @ s + B @ (phi @ theta + w_t)
    np.testing.assert_allclose(np.stack(states), ref.s, rtol=1e-5, atol=1e-6)


@pytest.fixture(scope="module")
def agent(linear_problem):
    return AskTell.from_problem(linear_problem, optax.sgd(0.05))


def test_calls_out_of_order_are_refused(agent):
    agent.reset()
    s = np.zeros(2)
    with pytest.raises(ValueError, match="observe: call act first"):
        agent.observe(s)
    agent.act(s, 0)
    with pytest.raises(ValueError, match="observe the state after the last act first"):
        agent.act(s, 1)
    agent.observe(s + 1)
    with pytest.raises(ValueError, match="expected step 1"):
        agent.act(s + 1, 2)
    with pytest.raises(ValueError, match="s differs from the state given to observe"):
        agent.act(s, 1)
    agent.reset()
    agent.act(s, 7)  # a new episode may start anywhere


def test_nan_state_is_refused_naming_the_step_and_theta_stays_finite(agent):
    agent.reset()
    theta = np.asarray(agent.theta).copy()
    s = np.array([0.1, -0.2])
    for t in range(3):
        agent.act(s, t)
        agent.observe(s)
    agent.act(s, 3)
    with pytest.raises(ValueError, match=r"s_next: non-finite value at step 4"):
        agent.observe(np.array([np.nan, 0.0]))
    with pytest.raises(ValueError, match=r"s: expected shape \(2,\) at step 0"):
        agent.reset() or agent.act(np.zeros(3), 0)
    np.testing.assert_array_equal(agent.theta, theta)
    assert np.all(np.isfinite(np.asarray(agent.theta)))


def test_bad_feature_map_is_refused(linear_problem):
    agent = AskTell(
        AskTell.from_problem(linear_problem, optax.sgd(0.1)).updater,
        np.zeros((5, 2)),
        features=lambda s, t: np.zeros(4),
        H=5,
    )
    with pytest.raises(ValueError, match=r"features: expected shape \(5,\) at step 0"):
        agent.act(np.zeros(2), 0)
