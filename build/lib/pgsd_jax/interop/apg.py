"""brax's analytic policy gradient (APG) on a task, as a peer of PGSD with the same policy class.

APG (``brax.training.agents.apg.train``) runs ``num_envs`` copies of the brax environment of the
task (:mod:`pgsd_jax.interop.brax_env`, reward = -cost) for ``horizon`` steps, backpropagates the
mean
reward through the simulator (reverse mode through MJX, every step), and takes one clipped Adam
step; the environments then continue from where they stopped. Here its policy is the PGSD
policy a = theta^T phi(s, t), started at the task's theta0, so the two methods differ only in
how they estimate the gradient. One APG update costs num_envs * horizon simulator steps.

Costs are reported as the mean one-step cost of an evaluation episode of ``episode_length``
steps from the task's start (brax's own evaluator: ``-eval/episode_reward / episode_length``).
"""

from __future__ import annotations

import contextlib
import io
import time
from typing import NamedTuple

import jax
import numpy as np

from pgsd_jax.core.problem import Problem
from pgsd_jax.interop.brax_env import brax_jax_compat, linear_apg_networks, make_env


class APGRun(NamedTuple):
    """steps (E,): simulator steps used before each evaluation; cost (E,): mean one-step cost
    of brax's evaluation episodes there; train_s (E,): APG's training wall time so far
    (compilation included, evaluation excluded); theta: (k, m) final; total_s: the whole call."""

    steps: np.ndarray
    cost: np.ndarray
    train_s: np.ndarray
    theta: np.ndarray
    total_s: float


def run_apg(
    problem: Problem,
    seed: int,
    policy_updates: int,
    *,
    learning_rate: float,
    horizon: int = 32,
    num_envs: int = 1,
    num_evals: int = 11,
    num_eval_envs: int = 8,
    episode_length: int = 500,
) -> APGRun:
    """brax APG from theta0 for ``policy_updates`` updates (see the module docstring)."""
    with contextlib.redirect_stdout(io.StringIO()):
        # deferred import: brax is an optional dependency (the [peers] extra)
        from brax.training.agents.apg import train as apg

    env = make_env(problem=problem)
    per_epoch = round(policy_updates / max(num_evals - 1, 1))
    points = []

    def progress(i, metrics):
        points.append(
            (
                i * per_epoch * num_envs * horizon,
                -float(metrics["eval/episode_reward"]) / episode_length,
                float(metrics.get("training/walltime", 0.0)),
            )
        )

    start = time.perf_counter()
    with brax_jax_compat():
        _, params, _ = apg.train(
            env,
            episode_length=episode_length,
            policy_updates=policy_updates,
            horizon_length=horizon,
            num_envs=num_envs,
            num_evals=num_evals,
            num_eval_envs=num_eval_envs,
            learning_rate=learning_rate,
            seed=seed,
            network_factory=linear_apg_networks(problem.theta0),
            progress_fn=progress,
        )
    total = time.perf_counter() - start
    steps, cost, train_s = (np.array(c) for c in zip(*points, strict=True))
    return APGRun(steps, cost, train_s, np.asarray(jax.device_get(params[1]["theta"])), total)
