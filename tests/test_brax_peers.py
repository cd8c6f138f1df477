"""brax's APG, PPO and ARS trainers through pgsd_jax.interop.brax on the linear task. Each
returns one TrainerRun whose first and last evaluations are the learner's own ``evaluate`` of
theta0 and of the returned theta on the same keys, and each trained: the learner's evaluation
of the returned theta is below theta0's. The linear PPO policy's mean at initialisation is
theta0^T phi, and the evaluation env's noise is the learner's."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("brax")  # the [peers] extra (installed by [dev])

from pgsd_jax.interop import brax as pgsd_brax
from pgsd_jax.learning import evaluation

EPISODE = 40
N_EVAL = 3
# Small everything (compiling a trainer dominates the time); step sizes at which two or four
# updates visibly lower the cost of the linear task's PD start.
PPO = dict(
    num_envs=8, batch_size=8, unroll_length=5, num_minibatches=2, value_hidden=(8,), init_std=0.2,
    learning_rate=1e-2,
)  # fmt: skip
PPO_STEPS = 8 * 2 * 8 * 5 * 2  # 16 iterations of batch_size * unroll_length * num_minibatches
ARS = dict(number_of_directions=2, top_directions=1, step_size=0.05, exploration_noise_std=0.05)
ARS_STEPS = 2 * (2 * 2 * EPISODE)  # 2 updates of 2 * directions episodes
APG = dict(horizon=10, num_envs=2, learning_rate=0.03)
APG_STEPS = 4 * 10 * 2  # 4 updates of num_envs * horizon steps
FELL_TO = 0.8  # the learner's evaluation of the returned theta, at most this times theta0's


@pytest.fixture(scope="module")
def keys():
    return jax.random.split(jax.random.PRNGKey(11), N_EVAL)


def learner_cost(problem, theta, keys) -> float:
    """The learner's own evaluation: mean one-step cost over the keys' EPISODE-step passes."""
    theta = np.broadcast_to(np.asarray(theta), (len(keys), *np.shape(theta)))
    return float(np.mean(evaluation.evaluate(problem, theta, keys, EPISODE)[0]))


@pytest.fixture(scope="module")
def pd_cost(linear_problem, keys):
    return learner_cost(linear_problem, linear_problem.theta0, keys)


def _recorded(train, problem, steps, keys, options, num_evals=3):
    """A run of a brax trainer wrapper asked for ``num_evals`` evaluations, with the progress
    it reported."""
    seen = []
    run = train(
        problem,
        0,
        steps,
        eval_keys=keys,
        episode_length=EPISODE,
        num_evals=num_evals,
        progress_fn=lambda step, m: seen.append((step, m)),
        **options,
    )
    return run, seen


@pytest.fixture(scope="module")
def ppo_run(linear_problem, keys):
    return _recorded(pgsd_brax.run_ppo, linear_problem, PPO_STEPS, keys, PPO)


@pytest.fixture(scope="module")
def ars_run(linear_problem, keys):
    # asked for 5: brax's ARS evaluates after the epoch that reaches each of its marks, 320 / 4
    # steps apart here, and each epoch is 160 steps, so it would pass two marks at once;
    # run_ars asks brax for the 3 that fit (ars_evaluations)
    return _recorded(pgsd_brax.run_ars, linear_problem, ARS_STEPS, keys, ARS, num_evals=5)


@pytest.fixture(scope="module")
def apg_run(linear_problem, keys):
    return _recorded(pgsd_brax.run_apg, linear_problem, APG_STEPS, keys, APG)


def check_run(run, seen, problem, total, keys, pd_cost, fell_to):
    assert isinstance(run, pgsd_brax.TrainerRun)
    assert run.steps.shape == run.cost.shape == run.train_s.shape == (3,)
    assert run.steps[0] == 0 and run.steps[-1] >= total
    assert np.all(np.diff(run.steps) > 0)
    assert np.all(np.isfinite(run.cost)) and np.all(run.cost > 0)
    assert np.all(np.diff(run.train_s) >= 0) and run.train_s[-1] > 0
    assert run.total_s >= run.train_s[-1]
    assert run.theta.shape == problem.theta0.shape and np.all(np.isfinite(run.theta))
    # progress_fn saw every evaluation, with finite brax metrics
    assert [s for s, _ in seen] == list(run.steps)
    assert all(np.isfinite(v) for _, m in seen for v in m.values())
    assert all("training/walltime" in m for _, m in seen[1:])
    # step 0 is theta0 through brax's Evaluator: the learner's evaluation, same keys and noise
    np.testing.assert_allclose(run.cost[0], pd_cost, rtol=1e-5)
    # the last point is brax's Evaluator on the returned theta: the learner's evaluation of it
    final = learner_cost(problem, run.theta, keys)
    np.testing.assert_allclose(run.cost[-1], final, rtol=1e-4)
    # it trained: on the same keys, the learner's evaluation of theta is below theta0's
    assert final < fell_to * pd_cost, (final, pd_cost)


@pytest.mark.slow  # trains PPO (compiling it dominates)
def test_ppo_trains_and_is_scored_by_the_learners_evaluation(
    ppo_run, linear_problem, keys, pd_cost
):
    run, seen = ppo_run
    check_run(run, seen, linear_problem, PPO_STEPS, keys, pd_cost, FELL_TO)
    assert run.steps[-1] == PPO_STEPS
    # the summed one-step cost metric of the Env agrees with the learner's evaluation
    np.testing.assert_allclose(seen[0][1]["eval/episode_cost"] / EPISODE, pd_cost, rtol=1e-5)
    normalizer, policy, value = run.params
    assert set(policy) == {"theta", "log_std"} and policy["log_std"].shape == (2,)


@pytest.mark.slow  # trains ARS
def test_ars_trains_and_is_scored_by_the_learners_evaluation(
    ars_run, linear_problem, keys, pd_cost
):
    run, seen = ars_run
    check_run(run, seen, linear_problem, ARS_STEPS, keys, pd_cost, FELL_TO)
    # the count peers allocates for before the run is the one brax made
    assert pgsd_brax.ars_evaluations(ARS_STEPS, EPISODE, 5, ARS) == len(run.steps) == 3
    np.testing.assert_array_equal(run.steps, [0, ARS_STEPS // 2, ARS_STEPS])  # epochs of 160


@pytest.mark.slow  # trains APG (reverse mode through the linear task)
def test_apg_trains_and_is_scored_by_the_learners_evaluation(
    apg_run, linear_problem, keys, pd_cost
):
    run, seen = apg_run
    check_run(run, seen, linear_problem, APG_STEPS, keys, pd_cost, FELL_TO)
    # 4 updates in num_evals - 1 = 2 epochs of 2: evaluations after 0, 2 and 4 updates
    np.testing.assert_array_equal(run.steps, [0, 2 * 10 * 2, 4 * 10 * 2])


def test_linear_ppo_mean_at_init_is_theta0_phi(linear_problem):
    p = linear_problem
    factory = pgsd_brax.linear_ppo_networks(p.theta0, init_std=0.3, value_hidden=(4,))
    nets = factory(p.task.k, p.task.m)
    params = nets.policy_network.init(jax.random.PRNGKey(0))
    env = pgsd_brax.make_env(p)
    state = env.step(env.reset(jax.random.PRNGKey(1)), jnp.array([0.2, -0.1]))
    phi = np.asarray(state.obs, np.float64)
    mean, std = nets.policy_network.apply(None, params, state.obs)
    np.testing.assert_allclose(mean, np.asarray(p.theta0, np.float64).T @ phi, rtol=1e-6)
    np.testing.assert_allclose(std, [0.3, 0.3], rtol=1e-6)
    np.testing.assert_allclose(nets.parametric_action_distribution.mode((mean, std)), mean)
    with pytest.raises(ValueError, match="theta0: expected shape"):
        factory(p.task.k + 1, p.task.m)
    with pytest.raises(ValueError, match="theta0: expected shape"):
        pgsd_brax.linear_apg_networks(p.theta0)(p.task.k, p.task.m + 1)


def test_eval_env_noise_is_the_learners(linear_problem, keys):
    # The evaluation env reproduces evaluate_steps' per-step costs for a theta other than theta0.
    p = linear_problem
    theta = np.asarray(p.theta0) + 0.05
    env = pgsd_brax.eval_env(p, EPISODE)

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
        pgsd_brax.run_ppo(linear_problem, 0, 10, eval_keys=keys, policy="cnn")
    with pytest.raises(ValueError, match="eval_keys: expected PRNG keys"):
        pgsd_brax.run_ars(linear_problem, 0, 10, eval_keys=np.zeros(3))
    with pytest.raises(ValueError, match="num_evals: expected at least 2"):
        pgsd_brax.run_ars(linear_problem, 0, 10, eval_keys=keys, num_evals=1)
    with pytest.raises(ValueError, match="num_timesteps: expected a positive step count"):
        pgsd_brax.run_apg(linear_problem, 0, 0, eval_keys=keys)
    with pytest.raises(ValueError, match="horizon: expected a positive integer"):
        pgsd_brax.run_apg(linear_problem, 0, 10, eval_keys=keys, horizon=0)
    with pytest.raises(ValueError, match="problem: expected a pgsd_jax.Problem"):
        pgsd_brax.run_apg("linear", 0, 10, eval_keys=keys)
    with pytest.raises(ValueError, match="init_std"):
        pgsd_brax.linear_ppo_networks(linear_problem.theta0, init_std=0.0)
