"""brax's APG, PPO and ARS trainers on a task, as peers of PGSD, scored as the learner is.

The trainers run unchanged (``brax.training.agents.{apg,ppo,ars}.train``) on the task's brax
Env (:mod:`pgsd_jax.interop.brax.env`: reward = -cost, observation = phi); this module supplies
their network factories (:mod:`pgsd_jax.interop.brax.networks`), their evaluation env and a
``progress_fn``, and returns one :class:`TrainerRun` whichever trainer ran.

Evaluation is the learner's (``learning.evaluation.evaluate``): the mean one-step cost of an
``episode_length``-step pass from the start, one pass per fixed evaluation key, with the
deterministic policy (PPO: the mean). brax's own Evaluator computes it at every point it calls
``progress_fn``, on the evaluation env (:func:`pgsd_jax.interop.brax.env.eval_env`) with its
reset keys replaced by the fixed ones, so

    cost = -eval/episode_reward / episode_length   (mean over the evaluation keys)

equals ``mean(evaluate(problem, theta, keys, episode_length)[0])`` for the linear policies
(``tests/test_brax_peers.py`` checks it). Training episodes are ``episode_length`` steps from
the task's start too (brax's EpisodeWrapper and AutoResetWrapper); the training envs' noise is
the Env's own running stream.

Environment steps are brax's own count: PPO num_envs * unroll_length per rollout, ARS
2 * number_of_directions * episode_length per update, APG num_envs * horizon per update (brax
passes APG's progress_fn the epoch; the steps are computed from it). Wall time is brax's
``training/walltime`` (training epochs only, the first one's compile included; evaluations
excluded).
"""

from __future__ import annotations

import inspect
import math
import time
from collections.abc import Callable, Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pgsd_jax.core.problem import Problem
from pgsd_jax.interop.brax.compat import brax_jax_compat, brax_training
from pgsd_jax.interop.brax.env import eval_env, make_env, wrap_fn
from pgsd_jax.interop.brax.networks import (
    linear_apg_networks,
    linear_ars_network,
    ppo_networks,
)


class TrainerRun(NamedTuple):
    """One trainer run. steps (E,): environment steps before each evaluation; cost (E,): the
    mean one-step evaluation cost there (module docstring); train_s (E,): brax's training wall
    time so far (compile included, evaluations excluded); theta: (k, m) the final linear policy,
    or None (PPO "mlp", "mlp_normal"); params: brax's final params tuple; metrics: brax's metrics
    dicts, one per evaluation, with "eval/cost" added; total_s: the whole call, evaluations and
    compiles included."""

    steps: np.ndarray
    cost: np.ndarray
    train_s: np.ndarray
    theta: np.ndarray | None
    params: tuple
    metrics: list
    total_s: float


def _recorder(episode_length: int, progress_fn, steps_of=int):
    """(points, metrics, record): record(i, m) appends (steps_of(i), cost, walltime)."""
    points, metrics = [], []

    def record(i, m):
        m = {k: float(np.asarray(v)) for k, v in m.items()}
        m["eval/cost"] = -m["eval/episode_reward"] / episode_length
        steps = int(steps_of(i))
        points.append((steps, m["eval/cost"], m.get("training/walltime", 0.0)))
        metrics.append(m)
        if progress_fn is not None:
            progress_fn(steps, m)

    return points, metrics, record


def _finish(points, metrics, params, theta, start) -> TrainerRun:
    steps, cost, train_s = (np.array(c) for c in zip(*points, strict=True))
    return TrainerRun(steps, cost, train_s, theta, params, metrics, time.perf_counter() - start)


def _check(problem, num_timesteps, eval_keys, episode_length, num_evals):
    if not isinstance(problem, Problem):
        raise ValueError(f"problem: expected a pgsd_jax.Problem, got {problem!r}")
    if isinstance(num_timesteps, bool) or not isinstance(num_timesteps, int | np.integer):
        raise ValueError(f"num_timesteps: expected an integer step count, got {num_timesteps!r}")
    if num_timesteps < 1:
        raise ValueError(f"num_timesteps: expected a positive step count, got {num_timesteps}")
    if np.ndim(eval_keys) != 2 or np.shape(eval_keys)[1] != 2:
        raise ValueError(f"eval_keys: expected PRNG keys (E, 2), got {np.shape(eval_keys)}")
    if episode_length < 1:
        raise ValueError(f"episode_length: expected a positive step count, got {episode_length}")
    if num_evals < 2:
        raise ValueError(f"num_evals: expected at least 2 (start and end), got {num_evals}")


def _shared(problem, seed, episode_length, eval_keys, record) -> dict:
    """The arguments brax's trainers take alike: the training and evaluation envs (the latter
    on the fixed evaluation keys), the seed and the progress recorder."""
    return {
        "environment": make_env(problem),
        "episode_length": episode_length,
        "seed": seed,
        "eval_env": eval_env(problem, episode_length),
        "num_eval_envs": len(eval_keys),
        "wrap_env_fn": wrap_fn(eval_keys),
        "progress_fn": record,
    }


def run_apg(
    problem: Problem,
    seed: int,
    num_timesteps: int,
    *,
    eval_keys,
    learning_rate: float = 1e-4,
    horizon: int = 32,
    num_envs: int = 1,
    episode_length: int = 500,
    num_evals: int = 11,
    progress_fn: Callable[[int, dict], None] | None = None,
    **apg_kwargs,
) -> TrainerRun:
    """brax APG from theta0 on ``problem`` for about ``num_timesteps`` environment steps.

    APG runs ``num_envs`` copies of the env for ``horizon`` steps, backpropagates the mean
    reward through the simulator (reverse mode through MJX, every step) and takes one clipped
    Adam step; the envs then continue. ceil(num_timesteps / (num_envs * horizon)) updates, in
    num_evals - 1 epochs of round(updates / (num_evals - 1)) (brax's split; steps (E,) are the
    ones run). eval_keys (E, 2): the fixed evaluation keys; apg_kwargs go to ``apg.train``."""
    _check(problem, num_timesteps, eval_keys, episode_length, num_evals)
    for field, value in (("horizon", horizon), ("num_envs", num_envs)):
        if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
            raise ValueError(f"{field}: expected a positive integer, got {value!r}")
    b = brax_training()
    updates = math.ceil(num_timesteps / (num_envs * horizon))
    per_epoch = int(np.round(updates / (num_evals - 1)))
    points, metrics, record = _recorder(
        episode_length, progress_fn, lambda i: i * per_epoch * num_envs * horizon
    )
    start = time.perf_counter()
    with brax_jax_compat():
        _, params, _ = b.apg.train(
            **_shared(problem, seed, episode_length, eval_keys, record),
            policy_updates=updates,
            horizon_length=horizon,
            num_envs=num_envs,
            num_evals=num_evals,
            learning_rate=learning_rate,
            network_factory=linear_apg_networks(problem.theta0),
            **apg_kwargs,
        )
    theta = np.asarray(jax.device_get(params[1]["theta"]))
    return _finish(points, metrics, params, theta, start)


def run_ppo(
    problem: Problem,
    seed: int,
    num_timesteps: int,
    *,
    eval_keys,
    policy: str = "linear",
    learning_rate: float = 3e-4,
    episode_length: int = 500,
    num_evals: int = 11,
    init_std: float = 0.1,
    value_hidden: Sequence[int] = (256,) * 5,
    progress_fn: Callable[[int, dict], None] | None = None,
    **ppo_kwargs,
) -> TrainerRun:
    """brax PPO on ``problem`` for ``num_timesteps`` environment steps (module docstring).

    policy: "linear" (from theta0), "mlp" (brax's default networks) or "mlp_normal" (the same,
    unsquashed Gaussian; :mod:`pgsd_jax.interop.brax.networks`); eval_keys (E, 2): the fixed
    evaluation keys (num_eval_envs = E); ppo_kwargs go to ``ppo.train`` (num_envs, batch_size,
    unroll_length, num_minibatches, ...). progress_fn(steps, metrics) gets brax's metrics with
    "eval/cost" added at each of the num_evals evaluations (the first at step 0)."""
    _check(problem, num_timesteps, eval_keys, episode_length, num_evals)
    factory = ppo_networks(policy, problem.theta0, init_std, value_hidden)
    b = brax_training()
    points, metrics, record = _recorder(episode_length, progress_fn)
    start = time.perf_counter()
    with brax_jax_compat():
        _, params, _ = b.ppo.train(
            **_shared(problem, seed, episode_length, eval_keys, record),
            num_timesteps=num_timesteps,
            learning_rate=learning_rate,
            network_factory=factory,
            num_evals=num_evals,
            deterministic_eval=True,
            **ppo_kwargs,
        )
    theta = np.asarray(jax.device_get(params[1]["theta"])) if policy == "linear" else None
    return _finish(points, metrics, params, theta, start)


def ars_epoch_steps(number_of_directions: int, episode_length: int, action_repeat: int = 1):
    """The most environment steps one brax ARS epoch takes: an episode for each sign of each
    direction, (episode_length // action_repeat) * action_repeat steps each (brax 0.14.2; fewer
    where episodes end early: brax counts the steps run)."""
    length = (int(episode_length) // int(action_repeat)) * int(action_repeat)
    return 2 * int(number_of_directions) * length


def ars_evaluations(num_timesteps: int, episode_length: int, num_evals: int, ars_kwargs) -> int:
    """The evaluations :func:`run_ars` makes of ``num_evals`` asked for, with ``ars_kwargs``
    its settings for ``ars.train``: at most num_timesteps // :func:`ars_epoch_steps` + 1, and
    at least 2.

    brax's ARS evaluates after the first epoch that reaches each of its num_evals - 1 step
    marks, num_timesteps // (num_evals - 1) apart; an epoch (both signs of every direction,
    an episode each: up to 2 * number_of_directions * episode_length steps, fewer where
    episodes end early) longer than that spacing passes two marks at once, and brax then makes
    fewer evaluations than asked (a task whose episodes run their whole length at its start:
    the double pendulum's stabilising theta0). Asking for no more than fit keeps the count
    certain (number_of_directions and action_repeat: brax's defaults where not given)."""
    defaults = inspect.signature(brax_training().ars.train).parameters
    directions, repeat = (
        ars_kwargs.get(k, defaults[k].default) for k in ("number_of_directions", "action_repeat")
    )
    epoch = ars_epoch_steps(directions, episode_length, repeat)
    return max(2, min(int(num_evals), int(num_timesteps) // epoch + 1))


def run_ars(
    problem: Problem,
    seed: int,
    num_timesteps: int,
    *,
    eval_keys,
    step_size: float = 0.015,
    exploration_noise_std: float = 0.025,
    episode_length: int = 500,
    num_evals: int = 11,
    progress_fn: Callable[[int, dict], None] | None = None,
    **ars_kwargs,
) -> TrainerRun:
    """brax ARS from theta0 on ``problem`` for ``num_timesteps`` environment steps (module
    docstring). ars_kwargs go to ``ars.train`` (number_of_directions, top_directions, ...).
    brax's ARS evaluates only after training epochs, so the start (theta0, step 0) is evaluated
    here by the same Evaluator path (a zero-step point, wall time 0) and prepended. It makes
    :func:`ars_evaluations` evaluations (num_evals, or fewer where an epoch is longer than
    their spacing)."""
    _check(problem, num_timesteps, eval_keys, episode_length, num_evals)
    num_evals = ars_evaluations(num_timesteps, episode_length, num_evals, ars_kwargs)
    b = brax_training()
    points, metrics, record = _recorder(episode_length, progress_fn)
    theta0_cost = start_cost(problem, eval_keys, episode_length)
    record(0, {"eval/episode_reward": -episode_length * theta0_cost})
    start = time.perf_counter()
    with brax_jax_compat():
        _, params, _ = b.ars.train(
            **_shared(problem, seed, episode_length, eval_keys, record),
            num_timesteps=num_timesteps,
            step_size=step_size,
            exploration_noise_std=exploration_noise_std,
            network_factory=linear_ars_network(problem.theta0),
            num_evals=num_evals - 1,
            **ars_kwargs,
        )
    return _finish(points, metrics, params, np.asarray(jax.device_get(params[1])), start)


_START_COSTS: dict = {}


def start_cost(problem: Problem, eval_keys, episode_length: int) -> float:
    """The evaluation cost of theta0 through brax's Evaluator on the evaluation env (what ARS
    does not report): a float, the mean over the E keys of eval_keys (E, 2). Remembered per
    (problem, keys, episode_length), as it is the same for every ARS run."""
    memo = (id(problem), np.asarray(eval_keys).tobytes(), int(episode_length))
    if memo in _START_COSTS and _START_COSTS[memo][0] is problem:
        return _START_COSTS[memo][1]
    b = brax_training()
    env = wrap_fn(eval_keys)(eval_env(problem, episode_length), episode_length)
    make_policy = b.ars_networks.make_inference_fn(
        linear_ars_network(problem.theta0)(problem.task.k, problem.task.m)
    )
    evaluator = b.acting.Evaluator(
        env, make_policy, len(eval_keys), episode_length, 1, jax.random.PRNGKey(0)
    )
    m = evaluator.run_evaluation((None, jnp.asarray(problem.theta0, jnp.float32)), {})
    _START_COSTS[memo] = (problem, -float(m["eval/episode_reward"]) / episode_length)
    return _START_COSTS[memo][1]
