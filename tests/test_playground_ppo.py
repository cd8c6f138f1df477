"""brax PPO on MuJoCo Playground at Playground's settings (pgsd_jax.interop.brax.playground,
``pgsd playground-ppo``): brax's step count for a budget by hand, bad input refused before
anything compiles, and (slow) a tiny run whose reported final return is a hand rollout of
Playground's env with the returned policy's mode on the Evaluator's own reset keys."""

from __future__ import annotations

import importlib.util
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from playground_hand import episode_returns, evaluator_env_keys

from pgsd_jax import cli
from pgsd_jax.envs.playground import load
from pgsd_jax.experiments.procedures import playground_ppo
from pgsd_jax.interop.brax import brax_training
from pgsd_jax.interop.brax import playground as pg

# the [peers] and [benchmarks] extras (installed by [dev]); looked up, not imported: importing
# brax and Playground at collection cost every worker 5 s
pytestmark = pytest.mark.skipif(
    not (importlib.util.find_spec("brax") and importlib.util.find_spec("mujoco_playground")),
    reason="needs brax and MuJoCo Playground (pip install -e '.[dev]')",
)

ENV = "CartpoleBalance"
# Tiny batches (compiling dominates): one training step is 4 * 30 * 2 = 240 env steps (30:
# Playground's unroll_length), 2 evaluations, no resets between them (brax compiles its
# between-epoch reset as a second program beside the first reset's: 5 s here): 240.
TINY_BATCHES = dict(num_envs=4, batch_size=4, num_minibatches=2)
TINY = {**TINY_BATCHES, "num_resets_per_eval": 0}
# and 200-step episodes, training and evaluation alike (the evaluation's unroll is sequential:
# at Playground's 1000 steps it was half the test's time)
TINY_EPISODE = 200
TINY_STEPS = 1 * 1 * 1 * 4 * 30 * 2
EVAL_ENVS = 3


def test_schedule_published_by_hand():
    """Playground's published control-suite settings: 60M requested, 9 intervals x 10 resets x
    ceil(60M / (9 * 10 * 983,040)) = 1 training step of 1024 * 30 * 32 env steps are run."""
    ppo, network = pg.train_settings(load.ppo_config(ENV), 60_000_000, num_evals=10)
    plan = pg.schedule(ppo)
    assert network == {}  # the control suite's config has none: brax's default networks
    assert plan.per_training_step == 1024 * 30 * 32 == 983_040
    assert plan.training_steps_per_epoch == 1
    assert plan.steps_run == 9 * 10 * 983_040 == 88_473_600
    assert load.ppo_config(ENV).num_timesteps == 60_000_000  # the cached config is untouched
    # 2 intervals x 10 resets x ceil(4801 / (2 * 10 * 240)) = 2 training steps of 240
    tiny, _ = pg.train_settings(load.ppo_config(ENV), 4_801, num_evals=3, overrides=TINY_BATCHES)
    assert pg.schedule(tiny)[:5] == (240, 2, 10, 2, 2 * 10 * 2 * 240)
    assert pg.schedule(tiny).least == 2 * 10 * 240


def test_changes_listed_beside_playground():
    s = playground_ppo.Settings(
        ENV, budget=2_949_120, num_evals=4, options={"num_resets_per_eval": 1}
    )
    ppo, _, plan = playground_ppo.check(s)
    assert plan.steps_run == 3 * 1 * 1 * 983_040 == 2_949_120
    assert playground_ppo.changes(s, ppo) == {
        "num_evals": [10, 4],
        "num_resets_per_eval": [10, 1],
        "num_timesteps": [60_000_000, 2_949_120],
    }


@pytest.mark.parametrize(
    "argv, field",
    [
        (["--id", "CartPoleBalance", "--budget", "100000000"], "--id"),
        (["--id", ENV, "--budget", "0"], "--budget"),
        (["--id", ENV, "--budget", "-5"], "--budget"),
        (["--id", ENV, "--budget", "3000000"], "--budget"),  # brax would run 88.5M
        (["--id", ENV, "--seeds", "0"], "--seeds"),
        (["--id", ENV, "--num-evals", "1"], "--num-evals"),
        (["--id", ENV, "--num-eval-envs", "0"], "--num-eval-envs"),
        (["--id", ENV, "--option", "num_envs=1000"], "--option: num_envs"),
        (["--id", ENV, "--option", "no_such_setting=1"], "--option: no_such_setting"),
        (["--id", ENV, "--option", "seed=3"], "--option: seed"),  # set by the command
        (["--id", ENV, "--option", "num_envs"], "--option"),
    ],
)
def test_bad_input_names_the_field(argv, field, monkeypatch, capsys, tmp_path):
    def compiled(*args, **kwargs):
        raise AssertionError("bad input reached an env or a trainer")

    monkeypatch.setattr(pg, "run_playground_ppo", compiled)
    monkeypatch.setattr(load, "load_env", compiled)
    assert cli.main(["playground-ppo", *argv, "--out", str(tmp_path / "out")]) == 2
    assert capsys.readouterr().err.startswith(f"pgsd: error: {field}")
    assert not (tmp_path / "out").exists()


def hand_return(
    env, params, seed: int, eval_index: int, num_eval_envs: int, length: int = 1000
) -> np.ndarray:
    """(num_eval_envs,) episode returns of the policy's mode (tanh of the mean of brax's policy
    network on normalised observations), by a lax.scan of Playground's env.reset / env.step,
    Playground's reward summed until the env's done or ``length`` steps, on the reset keys brax
    0.14.2's Evaluator uses at evaluation ``eval_index`` of ``ppo.train(seed=seed)``."""
    _, local_key = jax.random.split(jax.random.PRNGKey(seed))  # ppo.train's key chain
    _, _, eval_key = jax.random.split(jax.random.fold_in(local_key, 0), 3)
    env_keys = evaluator_env_keys(eval_key, eval_index, num_eval_envs)
    from brax.training.acme import running_statistics  # deferred import: brax is optional

    network = brax_training().ppo_networks.make_ppo_networks(
        env.observation_size, env.action_size, running_statistics.normalize
    )
    normalizer, policy, _ = params

    def act(obs):  # the policy's mode
        logits = network.policy_network.apply(normalizer, policy, obs)
        return jnp.tanh(logits[: env.action_size])

    return episode_returns(env, act, env_keys, length)


@pytest.mark.slow  # trains PPO on MJX (compiling the trainer and the evaluation)
def test_tiny_run_scores_by_hand_rollout(monkeypatch, capsys, tmp_path):
    """``pgsd playground-ppo`` on tiny batches: its record's final return is the hand rollout's
    mean return of the returned policy (the run's own, caught on its way out)."""
    runs, real = [], pg.run_playground_ppo
    monkeypatch.setattr(
        pg, "run_playground_ppo", lambda *a, **k: runs.append(real(*a, **k)) or runs[-1]
    )
    evaluators, evaluator = [], brax_training().acting.Evaluator
    init = evaluator.__init__
    monkeypatch.setattr(
        evaluator, "__init__", lambda self, *a, **k: evaluators.append(self) or init(self, *a, **k)
    )
    options = [f"--option={k}={v}" for k, v in {**TINY, "episode_length": TINY_EPISODE}.items()]
    argv = ["playground-ppo", "--id", ENV, "--budget", str(TINY_STEPS), "--num-evals", "2",
            "--num-eval-envs", str(EVAL_ENVS), *options, "--out", str(tmp_path)]  # fmt: skip
    assert cli.main(argv) == 0
    assert capsys.readouterr().err.count(f"{ENV} seed 0: eval") == 2  # a line per evaluation
    (run,) = runs
    (unroll,) = (e._generate_eval_unroll for e in evaluators)
    assert unroll._cache_size() == 1  # both evaluations ran one compiled unroll (brax_jax_compat)
    record = json.loads((tmp_path / "playground_ppo.json").read_text())
    np.testing.assert_array_equal(run.steps, [0, TINY_STEPS])
    assert record["per_seed"]["0"]["steps"] == [0, TINY_STEPS] == [0, record["env_steps"]]
    assert record["settings"]["ppo"]["unroll_length"] == 30  # Playground's, unchanged
    assert record["settings"]["network"]["policy_hidden_layer_sizes"] == [32, 32, 32, 32]
    assert record["changed_from_published"]["num_envs"] == [2048, 4]
    assert record["changed_from_published"]["num_resets_per_eval"] == [10, 0]
    assert record["published"]["env_steps"] == 88_473_600
    assert run.train_s[0] == 0.0 and run.train_s[1] > 0.0
    returns = hand_return(load.load_env(ENV), run.params, 0, 1, EVAL_ENVS, TINY_EPISODE)
    assert record["episode_length"] == TINY_EPISODE
    assert 0.0 < returns.mean() <= TINY_EPISODE  # Playground's rewards lie in [0, 1]
    np.testing.assert_allclose(record["final_return"]["mean"], returns.mean(), rtol=1e-5)
    np.testing.assert_allclose(run.episode_return_std[-1], returns.std(), rtol=1e-3, atol=1e-3)
