"""The episodic learner (pgsd_jax.learning.learn, Task.episode) against a hand loop, on the
linear task made episodic: random starts, episodes of 12 steps with H = 5 (the third window of
each episode is cut at 12), and a termination at |s_i| > 1.2 that cuts windows short."""

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from pgsd_jax import estimators
from pgsd_jax.core.problem import Episode, make_problem
from pgsd_jax.core.rollout import replay, rollout
from pgsd_jax.envs import linear
from pgsd_jax.learning import evaluation
from pgsd_jax.learning.learn import make_learner

L, H, U, THRESHOLD, DEAD, ALPHA = 12, 5, 24, 1.2, 7.0, 0.2
GOLDEN = Path(__file__).parent / "data" / "learn_continuing_6484189.npz"


@pytest.fixture(scope="module")
def problem():
    cfg = linear.Config(
        episodic=True,
        episode_length=L,
        start_std=0.8,
        terminate_at=THRESHOLD,
        dead_cost=DEAD,
        noise_std=0.1,
    )
    return linear.build(cfg)


def _live_steps(s, t):
    """Hand count of a window's steps that count: up to the episode's end and the first state
    s_j (j >= 1) beyond the threshold, which itself counts."""
    n = min(H, L - t)
    for j in range(1, H + 1):
        if np.max(np.abs(s[j])) > THRESHOLD:
            return min(n, j)
    return n


_rollout = jax.jit(rollout, static_argnums=6)


@jax.jit
def _exact_hand(problem, theta, trace, live):
    """jax.grad of the replayed window's cost over its live steps (live (H,) 0/1), / H."""
    Q, R = problem.cost_params["Q"], problem.cost_params["R"]

    def live_cost(th):
        s, u = replay(problem, th, trace)
        c = 0.5 * jnp.sum(Q * (s[1:] - trace.ref[1:]) ** 2, -1) + 0.5 * jnp.sum(R * u**2, -1)
        return jnp.sum(c * live)

    return jax.grad(live_cost)(theta) / H


def _hand_gradient(problem, name, theta, trace, n_live):
    """Algorithm 1 by hand with the steps after the cut dropped (pgsd), or jax.grad of the
    replayed window's live cost (exact)."""
    Q, R = np.asarray(problem.cost_params["Q"]), np.asarray(problem.cost_params["R"])
    if name == "pgsd":
        s, ref, u = (np.asarray(a, np.float64) for a in (trace.s, trace.ref, trace.u))
        g_s = Q * (s[1:] - ref[1:])
        g_u = R * u
        g_s[n_live:] = 0
        g_u[n_live:] = 0
        tail = np.cumsum(g_s[::-1], axis=0)[::-1]
        grad_u = tail @ np.asarray(problem.S, np.float64) + g_u
        return np.asarray(trace.phi, np.float64).T @ grad_u / H

    live = (np.arange(H) < n_live).astype(np.float32)
    return np.asarray(_exact_hand(problem, theta, trace, live), np.float64)


def _hand_loop(problem, name, key):
    """Episodes and windows as Python loops with the learner's key schedule."""
    task, params = problem.task, problem.params
    k_init, k = jax.random.split(key)
    x, theta = task.init(params, k_init), np.asarray(problem.theta0, np.float64)
    costs, episode_costs, episode_lens, windows = [], [], [], 0
    while windows < U:
        t, u_prev, total, steps = 0, jnp.zeros(task.m), 0.0, 0
        while windows < U:
            k, k_roll, _, k_reset = jax.random.split(k, 4)
            th = jnp.asarray(theta, jnp.float32)
            trace, x_end = _rollout(problem, th, x, jnp.asarray(t, jnp.int32), u_prev, k_roll, H)
            s, ref, u = (np.asarray(a, np.float64) for a in (trace.s, trace.ref, trace.u))
            n_live = _live_steps(s, t)
            Q, R = np.asarray(problem.cost_params["Q"]), np.asarray(problem.cost_params["R"])
            c = 0.5 * np.sum(Q * (s[1:] - ref[1:]) ** 2, 1) + 0.5 * np.sum(R * u**2, 1)
            c[n_live:] = DEAD
            costs.append(c)
            total, steps = total + c[:n_live].sum(), steps + n_live
            theta = theta - ALPHA * _hand_gradient(problem, name, th, trace, n_live)
            windows += 1
            if n_live < H or t + H >= L:
                x = task.init(params, k_reset)
                break
            x, t, u_prev = x_end, t + H, trace.u[-1]
        episode_costs.append(total)
        episode_lens.append(steps)
    return np.concatenate(costs), theta, np.asarray(episode_costs), np.asarray(episode_lens)


@pytest.mark.parametrize("name", ["pgsd", "exact"])
def test_episodic_learner_equals_a_hand_loop_over_episodes_and_windows(problem, name):
    keys = jax.random.split(jax.random.PRNGKey(3), 2)
    learner = make_learner(estimators.make(name), optax.sgd(ALPHA), U)
    result = jax.jit(jax.vmap(learner.run, in_axes=(0, None)))(keys, problem)
    terminated = 0
    for i, key in enumerate(keys):
        cost, theta, ep_cost, ep_len = _hand_loop(problem, name, key)
        np.testing.assert_allclose(np.asarray(result.cost[i]), cost, rtol=2e-5, atol=1e-6)
        np.testing.assert_allclose(np.asarray(result.theta[i]), theta, rtol=1e-4, atol=1e-6)
        n = len(ep_len)
        np.testing.assert_array_equal(np.asarray(result.episode_len[i][:n]), ep_len)
        np.testing.assert_allclose(np.asarray(result.episode_cost[i][:n]), ep_cost, rtol=2e-5)
        assert np.all(np.isnan(np.asarray(result.episode_cost[i][n:])))
        terminated += int(np.sum(ep_len[:-1] < L))
    assert terminated > 0  # the run exercises terminations, not only the length's cuts


def test_each_episode_starts_from_its_own_reset_draw(problem):
    learner = make_learner(estimators.make("pgsd"), optax.sgd(0.0), U)
    result = jax.jit(learner.run)(jax.random.PRNGKey(3), problem)
    episode, s = np.asarray(result.episode), np.asarray(result.s)
    first = np.flatnonzero(np.diff(episode, prepend=-1))  # each episode's first step
    starts = s[first]
    assert len(starts) > 3
    assert np.all(np.abs(np.diff(starts, axis=0)).max(axis=1) > 1e-3)  # fresh draws
    windows_start = first % H == 0  # episodes begin at window boundaries
    assert windows_start.all()


def test_continuing_learner_is_bit_identical_to_before_episodes():
    # Golden arrays of the default linear task's learners (3 seeds, 20 updates, pgsd at alpha 1
    # and exact at alpha 100, which diverges: the frozen seeds' NaNs), written by the learner at
    # commit 6484189, before episodic tasks, under the XLA flags of conftest.py
    # (regenerate them only on a JAX upgrade, from that commit).
    golden = np.load(GOLDEN)
    p = linear.build(linear.Config())
    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    for name, alpha in (("pgsd", 1.0), ("exact", 100.0)):
        learner = make_learner(estimators.make(name), optax.sgd(alpha), 20)
        result = jax.jit(jax.vmap(learner.run, in_axes=(0, None)))(keys, p)
        for field in ("cost", "s", "theta", "theta_hist", "diverged", "diverged_step"):
            want = golden[f"linear_{name}_{field}"]
            got = np.asarray(getattr(result, field))
            np.testing.assert_array_equal(got, want)  # NaN where diverged, on both
        assert result.live is None and result.episode_cost is None


def test_bad_episodes_are_refused_naming_the_field():
    with pytest.raises(ValueError, match="env.episode_length"):
        linear.Config(episodic=True, episode_length=0)
    p = linear.build(linear.Config())
    with pytest.raises(ValueError, match="env.episode_length"):
        make_problem(
            p.task._replace(episode=Episode(0)),
            p.cost,
            H=5,
            params=p.params,
            cost_params=p.cost_params,
            S=p.S,
        )
    wrong = p.task._replace(episode=Episode(10), init=lambda params, key: jnp.zeros(3))
    with pytest.raises(ValueError, match="env.reset"):
        make_problem(wrong, p.cost, H=5, params=p.params, cost_params=p.cost_params, S=p.S)


def _hand_pass(problem, theta, key, steps):
    """One evaluation pass by hand: the pass's states and controls from the rollout, the
    quadratic cost written out, and every step after the first state beyond the threshold
    (from s_1 on; that step counts) set to DEAD. Returns (costs (steps,), terminal step or
    None)."""
    k_init, k_noise = jax.random.split(key)
    x0 = problem.task.init(problem.params, k_init)
    trace, _ = _rollout(problem, theta, x0, jnp.int32(0), jnp.zeros(problem.task.m), k_noise, steps)
    s, ref, u = (np.asarray(a, np.float64) for a in (trace.s, trace.ref, trace.u))
    Q, R = np.asarray(problem.cost_params["Q"]), np.asarray(problem.cost_params["R"])
    c = 0.5 * np.sum(Q * (s[1:] - ref[1:]) ** 2, 1) + 0.5 * np.sum(R * u**2, 1)
    for j in range(steps):
        if np.max(np.abs(s[j + 1])) > THRESHOLD:
            c[j + 1 :] = DEAD
            return c, j
    return c, None


def test_an_evaluation_pass_stops_counting_at_a_termination(problem):
    """``learning.evaluation`` scores an episodic pass as the learner logs it: the step that
    reaches a terminal state counts, the ones after it read the dead cost."""
    theta = -np.asarray(problem.theta0)  # falls from some of these starts, not from all
    keys = jax.random.split(jax.random.PRNGKey(11), 6)
    thetas = np.broadcast_to(theta, (6, *theta.shape)).astype(np.float32)
    cost, _ = evaluation.evaluate_steps(problem, thetas, keys, L)
    ends = []
    for i, key in enumerate(keys):
        want, end = _hand_pass(problem, thetas[i], key, L)
        np.testing.assert_allclose(np.asarray(cost[i]), want, rtol=2e-5, atol=1e-6)
        ends.append(end)
    assert any(e is not None and e < L - 1 for e in ends), ends  # a pass cut short
    assert any(e is None for e in ends), ends  # and one that runs its whole episode
    mean, _ = evaluation.evaluate(problem, thetas, keys, L)
    np.testing.assert_allclose(np.asarray(mean), np.asarray(cost).mean(1), rtol=1e-6)
