"""The tasks as brax environments: shapes, reward = -cost, jit and vmap, the registry, and
reverse mode through the MJX arm (what brax's APG needs)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("brax")  # the [peers] extra (installed by [dev])

from pgsd_jax import envs
from pgsd_jax.core.rollout import rollout, trace_costs
from pgsd_jax.envs import linear
from pgsd_jax.experiments import tasks
from pgsd_jax.interop import brax as pgsd_brax
from pgsd_jax.learning import evaluation


def policy_rollout(env, theta, key, steps):
    """Run a = theta^T obs for ``steps`` env steps; returns (rewards (steps,), obs (steps+1, .))."""

    def body(state, _):
        nxt = env.step(state, state.obs @ theta)
        return nxt, (nxt.reward, nxt.obs)

    state = env.reset(key)
    _, (rewards, obs) = jax.lax.scan(body, state, None, length=steps)
    return rewards, jnp.concatenate([state.obs[None], obs])


def test_the_jax_shim_is_there_only_while_a_trainer_runs():
    if "device_put_replicated" in vars(jax):
        pytest.skip("this jax still has device_put_replicated")
    devices = jax.local_devices()
    x = {"a": np.arange(3.0), "b": np.float32(2.0)}
    with pgsd_brax.brax_jax_compat():
        y = jax.device_put_replicated(x, devices)
    assert "device_put_replicated" not in vars(jax)
    # the migration guide's replacement: one copy per device along a new leading axis
    assert y["a"].shape == (len(devices), 3) and y["b"].shape == (len(devices),)
    for i in range(len(devices)):
        np.testing.assert_array_equal(np.asarray(y["a"])[i], x["a"])
    assert set(y["a"].sharding.device_set) == set(devices)


def test_reset_and_step_shapes(linear_problem):
    env = pgsd_brax.make_env(problem=linear_problem)
    k, m = linear_problem.task.k, linear_problem.task.m
    assert (env.observation_size, env.action_size, env.backend) == (k, m, "mjx")
    state = env.reset(jax.random.PRNGKey(0))
    assert state.obs.shape == (k,) and state.reward.shape == () and state.done.shape == ()
    nxt = env.step(state, jnp.ones(m))
    assert nxt.obs.shape == (k,) and nxt.reward.shape == () and float(nxt.done) == 0.0
    assert int(nxt.pipeline_state["t"]) == 1
    assert not np.array_equal(nxt.info["noise_key"], state.info["noise_key"])
    env_s = pgsd_brax.make_env(problem=linear_problem, observation="state")
    assert env_s.observation_size == linear_problem.task.n
    assert env_s.reset(jax.random.PRNGKey(0)).obs.shape == (linear_problem.task.n,)


def test_reward_is_minus_the_learners_cost_without_noise(linear_problem):
    # With no noise the env and the learner's rollout execute the same closed loop.
    problem = linear_problem.replace(noise_std=jnp.zeros(linear_problem.task.m))
    env = pgsd_brax.make_env(problem=problem)
    theta = problem.theta0 + 0.05
    rewards, _ = jax.jit(lambda k: policy_rollout(env, theta, k, 30))(jax.random.PRNGKey(1))
    x0 = problem.task.init(problem.params, None)
    trace, _ = rollout(problem, theta, x0, jnp.int32(0), jnp.zeros(2), jax.random.PRNGKey(2), 30)
    cost = trace_costs(problem, trace)
    assert float(cost.min()) > 1e-4
    np.testing.assert_allclose(-rewards, cost, rtol=1e-5)


def test_reward_is_minus_the_cost_by_hand_with_noise(linear_problem):
    env = pgsd_brax.make_env(problem=linear_problem, observation="state")
    p = linear_problem
    Q, R = np.asarray(p.cost_params["Q"]), np.asarray(p.cost_params["R"])
    state = env.reset(jax.random.PRNGKey(3))
    for t in range(1, 6):
        a = jnp.array([0.3 * t, -0.2])
        state = env.step(state, a)
        e = np.asarray(state.obs) - np.asarray(p.task.reference(p.params, t))
        by_hand = 0.5 * np.sum(Q * e**2) + 0.5 * np.sum(R * np.asarray(a) ** 2)
        np.testing.assert_allclose(-float(state.reward), by_hand, rtol=1e-5)
        np.testing.assert_allclose(float(state.metrics["cost"]), by_hand, rtol=1e-5)


def test_jit_and_vmap_equal_a_loop(linear_problem):
    env = pgsd_brax.make_env(problem=linear_problem)
    keys = jax.random.split(jax.random.PRNGKey(4), 3)
    actions = jax.random.normal(jax.random.PRNGKey(5), (3, linear_problem.task.m))
    states = jax.jit(jax.vmap(env.reset))(keys)
    stepped = jax.jit(jax.vmap(env.step))(states, actions)
    assert stepped.obs.shape == (3, linear_problem.task.k) and stepped.reward.shape == (3,)
    for i in range(3):
        one = env.step(env.reset(keys[i]), actions[i])
        np.testing.assert_allclose(stepped.obs[i], one.obs, rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(stepped.reward[i], one.reward, rtol=1e-6)


def test_tasks_are_registered_with_brax_by_name():
    names = tasks.register_brax()
    assert {"pgsd-arm", "pgsd-linear"} <= set(names)
    registry, _ = pgsd_brax.brax_envs()
    env = registry.get_environment("pgsd-linear")
    assert env.observation_size == 5 and env.action_size == 2
    with pytest.raises(ValueError, match="observation: expected one of"):
        tasks.brax_env("linear", observation="pixels")
    with pytest.raises(ValueError, match="unknown task"):
        tasks.brax_env("nope")
    with pytest.raises(ValueError, match="problem: expected a pgsd_jax.Problem"):
        pgsd_brax.make_env("linear")


@pytest.mark.slow
def test_reverse_mode_through_the_mjx_arm_matches_forward_mode(arm_problem):
    # APG backpropagates through env steps. The arm has no constraints (contacts off, no
    # joint limits), so MJX never enters its constraint solver's while_loop: reverse mode works.
    env = pgsd_brax.make_env(problem=arm_problem)

    def episode_return(theta):
        return jnp.sum(policy_rollout(env, theta, jax.random.PRNGKey(6), 10)[0])

    theta = arm_problem.theta0
    v = jax.random.normal(jax.random.PRNGKey(7), theta.shape)

    @jax.jit  # both modes in one program: one trace and one compile of the MJX episode
    def both(theta):
        return jax.grad(episode_return)(theta), jax.jvp(episode_return, (theta,), (v,))[1]

    g_rev, d_fwd = both(theta)
    assert abs(float(d_fwd)) > 0
    np.testing.assert_allclose(jnp.sum(g_rev * v), d_fwd, rtol=1e-3)


def _conformance_run(problem, steps: int, episode: int):
    """Jitted: brax's EpisodeWrapper + AutoResetWrapper around the task's env, run for ``steps``
    with a = theta0^T obs; and the learner's rollout of the same closed loop for ``episode``
    steps. Returns (rewards, dones, obs, reset obs, learner's one-step costs)."""
    from brax.envs.wrappers import training as wrappers

    env = pgsd_brax.make_env(problem=problem)
    wrapped = wrappers.AutoResetWrapper(wrappers.EpisodeWrapper(env, episode, 1))
    theta = problem.theta0

    @jax.jit
    def run(key):
        def body(state, _):
            nxt = wrapped.step(state, state.obs @ theta)
            return nxt, (nxt.reward, nxt.done, nxt.obs)

        first = wrapped.reset(key)
        _, (rewards, dones, obs) = jax.lax.scan(body, first, None, length=steps)
        x0 = problem.task.init(problem.params, jax.random.split(key)[0])
        z = jnp.zeros(problem.task.m)
        trace, _ = rollout(problem, theta, x0, jnp.int32(0), z, jax.random.PRNGKey(9), episode)
        return rewards, dones, obs, first.obs, trace_costs(problem, trace)

    return run(jax.random.PRNGKey(8))


@pytest.mark.slow  # compiles the arm's and the MJCF task's MJX simulation
@pytest.mark.parametrize(
    "task, backend", [("arm", "mjx"), ("car", "native"), ("mjcf", "mjx"), ("quadruped", "native")]
)
def test_every_task_conforms_to_brax_through_its_training_wrappers(task, backend):
    """brax's API on every shipped task, under the wrappers its trainers use: shapes; ``done``
    only where the EpisodeWrapper ends an episode, then the AutoResetWrapper restarts from the
    reset observation; reward = -(the learner's logged one-step cost) along the same closed
    loop (noise off, so both execute the same steps; rollout's own cost, not the env's).
    The adapter never looks at the physics, so the car and the quadruped run it on native
    MuJoCo C (their MJX contacts took 18 and 29 s to compile here, twice: once per loop);
    MJX goes through the wrappers on the arm and the MJCF task, and tests/test_car.py and
    tests/test_quadruped.py check that both backends step alike."""
    module = envs.load(task)
    problem = module.build(module.Config(backend=backend))
    problem = problem.replace(noise_std=jnp.zeros(problem.task.m))
    episode = 2 if task == "quadruped" else 3  # a quadruped step is a whole jump
    rewards, dones, obs, first_obs, costs = jax.device_get(
        _conformance_run(problem, 2 * episode, episode)
    )
    k = problem.task.k
    assert rewards.shape == dones.shape == (2 * episode,) and obs.shape == (2 * episode, k)
    np.testing.assert_array_equal(dones, np.tile(np.r_[np.zeros(episode - 1), 1.0], 2))
    np.testing.assert_allclose(obs[episode - 1], first_obs, rtol=1e-6, atol=1e-7)  # restarted
    assert np.all(np.isfinite(costs)) and np.any(costs != 0)
    np.testing.assert_allclose(-rewards[:episode], costs, rtol=2e-5, atol=1e-7)
    np.testing.assert_allclose(-rewards[episode:], costs, rtol=2e-5, atol=1e-7)  # same again


L, THRESHOLD, DEAD = 12, 1.2, 7.0


def test_a_terminal_state_ends_the_episode_and_its_reward_carries_the_dead_cost():
    """The linear task made episodic, with a termination at |s_i| > 1.2 and no noise: the env
    sets ``done`` at the first terminal state and only there; that step's reward is -(its cost
    + DEAD x the L - tau steps it no longer runs), the costs written out by hand from the
    states the env observes; under the wrappers brax's trainers use (episodes of L steps) the
    return up to ``done`` is the same and the next step restarts where the episode began; and
    it is -L times the learner's evaluation cost of the same start (``learning.evaluation``,
    masked after the termination)."""
    from brax.envs.wrappers import training as wrappers  # brax is optional: after importorskip

    cfg = linear.Config(episodic=True, episode_length=L, start_std=0.8, terminate_at=THRESHOLD,
                        dead_cost=DEAD, noise_std=0.0)  # fmt: skip
    problem = linear.build(cfg)
    theta = -problem.theta0  # falls from some starts (tests/test_episodic.py)
    env = pgsd_brax.make_env(problem, observation="state")
    wrapped = wrappers.AutoResetWrapper(wrappers.EpisodeWrapper(env, L, 1))
    task, params = problem.task, problem.params

    def scan(e, key, steps):
        def body(state, _):
            u = task.features(params, state.obs, state.pipeline_state["t"]) @ theta
            nxt = e.step(state, u)
            return nxt, (nxt.reward, nxt.done, nxt.obs, u)

        first = e.reset(key)
        return first.obs, jax.lax.scan(body, first, None, length=steps)[1]

    @jax.jit
    def run(key):
        return scan(env, key, L), scan(wrapped, key, L + 1)

    Q, R = np.asarray(problem.cost_params["Q"]), np.asarray(problem.cost_params["R"])
    ref = np.stack([np.asarray(task.reference(params, j)) for j in range(1, L + 1)])
    cut = 0
    for i in range(8):
        key = jax.random.PRNGKey(20 + i)
        (s0, (reward, done, s, u)), (w_s0, (w_reward, w_done, w_s, _)) = jax.device_get(run(key))
        c = 0.5 * np.sum(Q * (s - ref) ** 2, 1) + 0.5 * np.sum(R * u**2, 1)  # step j: s_{j+1}
        far = np.max(np.abs(s), 1) > THRESHOLD
        tau = int(np.argmax(far)) + 1 if far.any() else L  # live steps
        np.testing.assert_array_equal(done[:tau], np.r_[np.zeros(tau - 1), float(tau < L)])
        np.testing.assert_allclose(-reward[: tau - 1], c[: tau - 1], rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(-reward[tau - 1], c[tau - 1] + DEAD * (L - tau), rtol=1e-5)
        cut += tau < L
        # brax's wrappers: done at tau (the episode's end when it does not fall), the same
        # rewards, then the start again
        np.testing.assert_array_equal(w_done[:tau], np.r_[np.zeros(tau - 1), 1.0])
        np.testing.assert_allclose(w_reward[:tau], reward[:tau], rtol=1e-6)
        np.testing.assert_allclose(w_s[tau - 1], w_s0, rtol=1e-6)
        evaluated = evaluation.evaluate(problem, np.asarray(theta)[None], key[None], L)[0]
        np.testing.assert_allclose(-reward[:tau].sum() / L, float(evaluated[0]), rtol=1e-5)
    assert 0 < cut < 8  # some starts fall, some do not
