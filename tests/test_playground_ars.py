"""brax ARS on MuJoCo Playground at brax's defaults (pgsd_jax.interop.brax.playground_ars,
``pgsd playground-ars``): brax's epoch arithmetic by hand, bad input refused before anything
compiles, and (slow) a tiny run whose reported final return is a hand rollout of Playground's
env with the returned linear policy on the Evaluator's own reset keys."""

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
from pgsd_jax.experiments.procedures import playground_ars
from pgsd_jax.interop.brax import playground_ars as pa

# the [peers] and [benchmarks] extras (installed by [dev]); looked up, not imported
pytestmark = pytest.mark.skipif(
    not (importlib.util.find_spec("brax") and importlib.util.find_spec("mujoco_playground")),
    reason="needs brax and MuJoCo Playground (pip install -e '.[dev]')",
)

ENV = "CartpoleBalance"
# Tiny epochs (compiling dominates): 2 directions and their antitheses, 100-step episodes: an
# epoch is 2 * 2 * 100 = 400 env steps. The run is one epoch and one evaluation: brax compiles
# its training epoch again for the second epoch (on jax 0.10 the first epoch's outputs carry the
# inner pmap's mesh axis in their types; jax_explain_cache_misses shows it), 2.3 s here.
TINY = {"number_of_directions": 2, "top_directions": 2, "episode_length": 100}
TINY_EPOCH = 2 * 2 * 100
EVAL_ENVS = 3


def test_defaults_and_schedule_by_hand():
    """brax 0.14.2's ARS defaults (as the module docstring states them) and its epoch count:
    4,915,200 steps (PPO's budget in the docs) run ceil(4,915,200 / 120,000) = 41 epochs."""
    ars = pa.ars_settings(4_915_200, num_evals=6)
    assert (ars["number_of_directions"], ars["top_directions"]) == (60, 20)
    assert (ars["step_size"], ars["exploration_noise_std"]) == (0.015, 0.025)
    assert ars["normalize_observations"] is False and ars["episode_length"] == 1000
    assert pa.ars_schedule(ars) == (120_000, 41, 4_920_000)
    tiny = pa.ars_settings(2 * TINY_EPOCH, num_evals=2, overrides=TINY)
    assert pa.ars_schedule(tiny) == (TINY_EPOCH, 2, 2 * TINY_EPOCH)
    repeat = pa.ars_settings(
        1000, num_evals=1, overrides={"episode_length": 101, "action_repeat": 2}
    )
    assert pa.ars_schedule(repeat).per_epoch == 2 * 60 * 100  # 50 steps of 2
    s = playground_ars.Settings(ENV, budget=480_000, num_evals=4, options={"step_size": 0.02})
    ars, plan = playground_ars.check(s)
    assert plan.epochs == 4 and playground_ars.changes(ars) == {"step_size": [0.015, 0.02]}
    # the default budget is Playground's published PPO num_timesteps
    _, plan = playground_ars.check(playground_ars.Settings(ENV))
    assert plan.steps_run == 500 * 120_000 == load.ppo_config(ENV).num_timesteps


@pytest.mark.parametrize(
    "argv, field",
    [
        (["--id", "CartPoleBalance"], "--id"),
        (["--id", ENV, "--budget", "0"], "--budget"),
        (["--id", ENV, "--budget", "50000"], "--budget"),  # brax would run 120,000
        (["--id", ENV, "--budget", "240000", "--num-evals", "3"], "--num-evals"),  # 2 epochs
        (["--id", ENV, "--seeds", "0"], "--seeds"),
        (["--id", ENV, "--num-evals", "0"], "--num-evals"),
        (["--id", ENV, "--num-eval-envs", "0"], "--num-eval-envs"),
        (["--id", ENV, "--option", "no_such_setting=1"], "--option: no_such_setting"),
        (["--id", ENV, "--option", "seed=3"], "--option: seed"),  # set by the command
        (["--id", ENV, "--option", "number_of_directions=0"], "--option: number_of_directions"),
        (["--id", ENV, "--option", "step_size=-0.1"], "--option: step_size"),
        (["--id", ENV, "--option", "step_size"], "--option"),
        (["--id", ENV, "--grid", "exploration_noise_std=0.1,0.3"], "--grid"),  # without --tune
        (["--id", ENV, "--tune", "--grid", "step_size=0.1"], "--grid"),  # the tuned step itself
        (["--id", ENV, "--tune", "--grid", "exploration_noise_std=0"], "--grid"),
        (["--id", ENV, "--tune", "--tune-frac", "0"], "--tune-frac"),
        (["--id", ENV, "--tune", "--tune-seeds", "0"], "--tune-seeds"),
        (["--id", ENV, "--tune", "--validate", "-1"], "--validate"),
        (["--id", ENV, "--tune", "--factors", "1"], "--factors"),
        (["--id", ENV, "--tune", "--factors", "a,b"], "--factors"),
    ],
)
def test_bad_input_names_the_field(argv, field, monkeypatch, capsys, tmp_path):
    def compiled(*args, **kwargs):
        raise AssertionError("bad input reached an env or a trainer")

    monkeypatch.setattr(pa, "run_playground_ars", compiled)
    monkeypatch.setattr(load, "load_env", compiled)
    assert cli.main(["playground-ars", *argv, "--out", str(tmp_path / "out")]) == 2
    assert capsys.readouterr().err.startswith(f"pgsd: error: {field}")
    assert not (tmp_path / "out").exists()


def hand_return(env, W, seed: int, eval_index: int, num_eval_envs: int, length: int):
    """(num_eval_envs,) episode returns of a = obs W, by a lax.scan of Playground's env.reset /
    env.step, Playground's reward summed until the env's done or ``length`` steps, on the reset
    keys brax 0.14.2's Evaluator uses at evaluation ``eval_index`` of ``ars.train(seed=seed)``."""
    _, _, eval_key, _ = jax.random.split(jax.random.PRNGKey(seed), 4)  # ars.train's key chain
    env_keys = evaluator_env_keys(eval_key, eval_index, num_eval_envs)
    return episode_returns(env, lambda obs: obs @ W, env_keys, length)


@pytest.mark.slow  # trains ARS on MJX (compiling the epoch and the evaluation)
def test_tiny_run_scores_by_hand_rollout(monkeypatch, capsys, tmp_path):
    """``pgsd playground-ars`` on tiny epochs: its record's final return is the hand rollout's
    mean return of the returned W (the run's own, caught on its way out)."""
    runs, real = [], pa.run_playground_ars
    monkeypatch.setattr(
        pa, "run_playground_ars", lambda *a, **k: runs.append(real(*a, **k)) or runs[-1]
    )
    options = [f"--option={k}={v}" for k, v in TINY.items()]
    argv = ["playground-ars", "--id", ENV, "--budget", str(TINY_EPOCH), "--num-evals", "1",
            "--num-eval-envs", str(EVAL_ENVS), *options, "--out", str(tmp_path)]  # fmt: skip
    assert cli.main(argv) == 0
    assert capsys.readouterr().err.count(f"{ENV} seed 0: eval 1/1 at 400 env steps") == 1
    (run,) = runs
    record = json.loads((tmp_path / "playground_ars.json").read_text())
    # the evaluation after the epoch, at brax's own count of active steps (no terminations)
    assert record["per_seed"]["0"]["steps"] == [TINY_EPOCH] == run.steps.tolist()
    assert record["env_steps"] == TINY_EPOCH
    assert record["changed_from_brax_defaults"]["number_of_directions"] == [60, 2]
    assert record["ppo_published_num_timesteps"] == load.ppo_config(ENV).num_timesteps
    _, W = run.params
    env = load.load_env(ENV)
    assert np.shape(W) == (env.observation_size, env.action_size) and np.abs(W).max() > 0
    returns = hand_return(env, jnp.asarray(W), 0, 0, EVAL_ENVS, TINY["episode_length"])
    assert 0.0 < returns.mean() <= TINY["episode_length"]  # Playground's rewards lie in [0, 1]
    np.testing.assert_allclose(record["final_return"]["mean"], returns.mean(), rtol=1e-5)
    np.testing.assert_allclose(run.episode_return_std[-1], returns.std(), rtol=1e-3, atol=1e-3)


def test_tune_runs_pgsd_tunes_search_on_the_trainer_and_counts_its_cost(monkeypatch):
    """``tune``: the search's cells are trainer runs on the tuning seeds (1000, 1001) at
    tune_frac of the budget, alpha 0 is a run with step_size 0 (W stays 0), the choice is
    validated on seeds 2000.. and the final runs use it; every run's env steps are counted.
    A stand-in trainer (no compiling): its return rises with the step size up to 0.06, and
    above 0.1 it ends below W = 0's, which the protocol must count as unstable."""
    calls = []
    top = lambda a: 0.5 + 0.4 * min(a, 0.06) / 0.06 if a <= 0.1 else 0.2  # noqa: E731
    monkeypatch.setattr(pa, "run_playground_ars", stand_in(calls, top))
    monkeypatch.setattr(load, "load_env", lambda env_id: None)
    s = playground_ars.Settings(ENV, budget=4_800_000, seeds=2, tune=True, validate=3)
    record = playground_ars.run(s)
    t = record["tuning"]
    tuning = [c for c in calls if c[0] >= 1000]
    assert {c[0] for c in tuning} == {1000, 1001, 2000, 2001, 2002}
    assert {(c[2], c[3]) for c in tuning} == {(2_400_000, 6)}  # half the budget, 6 evaluations
    assert {c[0] for c in tuning if c[1] == 0.0} == {1000, 1001, 2000, 2001, 2002}
    assert t["runs"] == len(tuning) == len(set(tuning))  # no cell run twice
    assert t["env_steps"] == len(tuning) * 2_400_000 and t["steps_per_run"] == 2_400_000
    chosen = t["search"]["alpha"]
    cells = t["search"]["cells"][0]["cells"]
    stable = [c["alpha"] for c in cells if not any(c["unstable"])]  # "unstable": per seed
    assert all(all(c["unstable"]) for c in cells if c["alpha"] > 0.1)  # below W = 0 at the end
    assert any(c["alpha"] > 0.1 for c in cells)  # the search reached the edge
    assert chosen in stable and chosen <= max(stable) / 2  # the "region" rule's margin
    finals = [c for c in calls if c[0] < 1000]
    assert finals == [(0, chosen, 4_800_000, 6), (1, chosen, 4_800_000, 6)]
    assert record["changed_from_brax_defaults"] == {"step_size": [0.015, chosen]}
    assert record["final_return"]["mean"] == pytest.approx(1000 * top(chosen))


def test_a_tune_where_no_step_size_is_stable_is_recorded_and_runs_no_finals(monkeypatch):
    """Where every step size ends below W = 0's return (CartpoleBalance from W = 0, at brax's
    default step size among others), the protocol chooses none: the record keeps the search
    and its cost, and no final seed runs."""
    calls = []
    monkeypatch.setattr(pa, "run_playground_ars", stand_in(calls, lambda a: 0.5 - a))
    monkeypatch.setattr(load, "load_env", lambda env_id: None)
    s = playground_ars.Settings(ENV, budget=4_800_000, seeds=2, tune=True, validate=3)
    record = playground_ars.run(s)
    assert record["final_return"] is None and record["per_seed"] == {}
    assert all(seed >= 1000 for seed, *_ in calls)  # tuning runs only
    t = record["tuning"]
    assert t["search"]["alpha"] is None and t["runs"] == len(calls) > 0
    assert t["search"]["cells_run"] == len({a for _, a, *_ in calls if a > 0})
    assert all(all(c["unstable"]) for c in t["search"]["cells"][0]["cells"])


def stand_in(calls: list, top, length: int = 1000):
    """A stand-in for brax's ARS (no compiling): its return rises linearly over the run from
    half the episode to ``top(step_size)`` of it; each call logged in ``calls``."""

    def run(env, seed, steps, *, num_evals, num_eval_envs, progress_fn=None, **options):
        a = options["step_size"]
        calls.append((seed, a, steps, num_evals))
        ret = length * np.linspace(0.5, top(a), num_evals)
        settings = {"ars": pa.ars_settings(steps, num_evals=num_evals, overrides=options)}
        zeros = np.zeros(num_evals)
        plan = pa.ars_schedule(settings["ars"])
        at = plan.per_epoch * np.linspace(1, plan.epochs, num_evals).round()  # ends at steps_run
        return pa.PlaygroundRun(at, ret, zeros, zeros, 0.0, settings, (None, None), [])

    return run
