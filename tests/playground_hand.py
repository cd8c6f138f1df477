"""Hand rollouts of Playground's env on the reset keys brax 0.14.2's Evaluator uses, for the
tests of ``pgsd playground-ppo`` and ``pgsd playground-ars`` (not collected: no test_ prefix)."""

from __future__ import annotations

import jax
import numpy as np


def evaluator_env_keys(eval_key, eval_index: int, num_eval_envs: int):
    """(num_eval_envs, 2) the env keys of brax's Evaluator at evaluation ``eval_index``, from
    the trainer's evaluation key ``eval_key``."""
    for _ in range(eval_index + 1):  # Evaluator.run_evaluation, once per evaluation
        eval_key, unroll_key = jax.random.split(eval_key)
    reset_keys = jax.random.split(unroll_key, num_eval_envs)
    # Playground's BraxAutoResetWrapper.reset: split(rng)[..., 1] of raw (2,) uint32 keys takes
    # the last axis, so the env's key is the second word of each of the two halves
    return jax.vmap(jax.random.split)(reset_keys)[..., 1]


def episode_returns(env, act, env_keys, length: int) -> np.ndarray:
    """(len(env_keys),) returns of a = act(obs), by a lax.scan of Playground's env.reset /
    env.step: its reward summed until the env's done or ``length`` steps."""

    def episode(key):
        def step(carry, _):
            state, alive, total = carry
            state = env.step(state, act(state.obs))
            return (state, alive * (1.0 - state.done), total + alive * state.reward), None

        (_, _, total), _ = jax.lax.scan(step, (env.reset(key), 1.0, 0.0), None, length=length)
        return total

    return np.asarray(jax.jit(jax.vmap(episode))(env_keys))
