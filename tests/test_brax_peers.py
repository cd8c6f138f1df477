"""brax's PPO and ARS trainers through pgsd_jax.interop.brax_trainers on the linear task: two
training iterations each return finite metrics of the stated structure, evaluation through
brax's Evaluator equals the learner's ``evaluate`` at theta0, and the linear PPO policy's mean at
initialisation is theta0^T phi."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("brax")  # the [peers] extra (installed by [dev])

from pgsd_jax.interop import brax_env, brax_trainers
from pgsd_jax.learning import evaluation

EPISODE = 40
N_EVAL = 3
# Small everything: two training iterations, tiny critic (compiling PPO dominates the time).
PPO = dict(
    num_envs=8, batch_size=8, unroll_length=5, num_minibatches=2, value_hidden=(8,), init_std=0.2
)
PPO_STEPS = 2 * 8 * 5 * 2  # 2 iterations of batch_size * unroll_length * num_minibatches
ARS = dict(number_of_directions=2, top_directions=1)
ARS_STEPS = 2 * (2 * 2 * EPISODE)  # 2 updates of 2 * directions episodes


@pytest.fixture(scope="module")
def keys():
    return jax.random.split(jax.random.PRNGKey(11), N_EVAL)


@pytest.fixture(scope="module")
def pd_cost(linear_problem, keys):
    theta0 = np.broadcast_to(linear_problem.theta0, (N_EVAL, *linear_problem.theta0.shape))
    return float(np.mean(evaluation.evaluate(linear_problem, theta0, keys, EPISODE)[0]))


def _recorded(train, problem, steps, keys, options):
    """A 3-evaluation run of a brax trainer wrapper, with the progress it reported."""
    seen = []
    run = train(
        problem,
        0,
        steps,
        eval_keys=keys,
        episode_length=EPISODE,
        num_evals=3,
        progress_fn=lambda step, m: seen.append((step, m)),
        **options,
    )
    return run, seen


@pytest.fixture(scope="module")
def ppo_run(linear_problem, keys):
    return _recorded(brax_trainers.run_ppo, linear_problem, PPO_STEPS, keys, PPO)


@pytest.fixture(scope="module")
def ars_run(linear_problem, keys):
    return _recorded(brax_trainers.run_ars, linear_problem, ARS_STEPS, keys, ARS)


def check_structure(run, seen, problem, total):
    assert isinstance(run, brax_trainers.TrainerRun)
    assert run.steps.shape == run.cost.shape == run.train_s.shape == (3,)
    assert run.steps[0] == 0 and run.steps[-1] >= total
    assert np.all(np.diff(run.steps) > 0)
    assert np.all(np.isfinite(run.cost)) and np.all(run.cost > 0)
    assert np.all(np.diff(run.train_s) >= 0) and run.train_s[-1] > 0
    assert run.total_s >= run.train_s[-1]
    assert run.theta.shape == problem.theta0.shape and np.all(np.isfinite(run.theta))
    assert not np.allclose(run.theta, problem.theta0)  # it trained
    # progress_fn saw every evaluation, with brax's metrics and the cost
    assert [s for s, _ in seen] == list(run.steps)
    for (_, m), cost in zip(seen, run.cost, strict=True):
        assert m["eval/cost"] == cost
        np.testing.assert_allclose(m["eval/cost"], -m["eval/episode_reward"] / EPISODE)
        assert all(np.isfinite(v) for v in m.values())
    assert all("training/walltime" in m for _, m in seen[1:])


def test_ppo_two_iterations(ppo_run, linear_problem, pd_cost):
    run, seen = ppo_run
    check_structure(run, seen, linear_problem, PPO_STEPS)
    assert run.steps[-1] == PPO_STEPS
    # step 0 is theta0 through brax's Evaluator: the learner's evaluation, same keys and noise
    np.testing.assert_allclose(run.cost[0], pd_cost, rtol=1e-5)
    # the summed one-step cost metric of the Env agrees with the reward
    np.testing.assert_allclose(seen[0][1]["eval/episode_cost"] / EPISODE, pd_cost, rtol=1e-5)
    normalizer, policy, value = run.params
    assert set(policy) == {"theta", "log_std"} and policy["log_std"].shape == (2,)


def test_ars_two_iterations(ars_run, linear_problem, pd_cost):
    run, seen = ars_run
    check_structure(run, seen, linear_problem, ARS_STEPS)
    np.testing.assert_allclose(run.cost[0], pd_cost, rtol=1e-5)
    # the final point is brax's Evaluator on the returned theta: the learner's evaluation of it
    theta = np.broadcast_to(run.theta, (N_EVAL, *run.theta.shape))
    keys = jax.random.split(jax.random.PRNGKey(11), N_EVAL)
    final = float(np.mean(evaluation.evaluate(linear_problem, theta, keys, EPISODE)[0]))
    np.testing.assert_allclose(run.cost[-1], final, rtol=1e-4)


def test_linear_ppo_mean_at_init_is_theta0_phi(linear_problem):
    p = linear_problem
    factory = brax_trainers.linear_ppo_networks(p.theta0, init_std=0.3, value_hidden=(4,))
    nets = factory(p.task.k, p.task.m)
    params = nets.policy_network.init(jax.random.PRNGKey(0))
    env = brax_env.make_env(p)
    state = env.step(env.reset(jax.random.PRNGKey(1)), jnp.array([0.2, -0.1]))
    phi = np.asarray(state.obs, np.float64)
    mean, std = nets.policy_network.apply(None, params, state.obs)
    np.testing.assert_allclose(mean, np.asarray(p.theta0, np.float64).T @ phi, rtol=1e-6)
    np.testing.assert_allclose(std, [0.3, 0.3], rtol=1e-6)
    np.testing.assert_allclose(nets.parametric_action_distribution.mode((mean, std)), mean)
    with pytest.raises(ValueError, match="theta0: expected shape"):
        factory(p.task.k + 1, p.task.m)


def test_eval_env_noise_is_the_learners(linear_problem, keys):
    # The evaluation env reproduces evaluate_steps' per-step costs for a theta other than theta0.
    p = linear_problem
    theta = np.asarray(p.theta0) + 0.05
    env = brax_trainers.eval_env(p, EPISODE)

    def costs(key):
        def body(state, _):
            nxt = env.step(state, state.obs @ theta)
            return nxt, nxt.metrics["cost"]

        return jax.lax.scan(body, env.reset(key), None, length=EPISODE)[1]

    got = jax.jit(jax.vmap(costs))(keys)
    want, _ = evaluation.evaluate_steps(
        p, np.broadcast_to(theta, (N_EVAL, *theta.shape)), keys, EPISODE
    )
    np.testing.assert_allclose(got, want, rtol=1e-5)


def test_bad_arguments(linear_problem, keys):
    with pytest.raises(ValueError, match="policy: expected one of"):
        brax_trainers.run_ppo(linear_problem, 0, 10, eval_keys=keys, policy="cnn")
    with pytest.raises(ValueError, match="eval_keys: expected PRNG keys"):
        brax_trainers.run_ars(linear_problem, 0, 10, eval_keys=np.zeros(3))
    with pytest.raises(ValueError, match="num_evals: expected at least 2"):
        brax_trainers.run_ars(linear_problem, 0, 10, eval_keys=keys, num_evals=1)
    with pytest.raises(ValueError, match="init_std"):
        brax_trainers.linear_ppo_networks(linear_problem.theta0, init_std=0.0)
