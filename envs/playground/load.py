"""MuJoCo Playground as an optional dependency: its environments loaded offline, on MJX's JAX
implementation (``impl = "jax"``: the one JAX differentiates; Playground's default, "warp",
is not), and the ids this project knows how to learn.

    env = load_env("CartpoleBalance")     # a mujoco_playground MjxEnv
    env.reset(key) -> State;  env.step(State, action) -> State   (State: data, obs, reward, ...)

Playground is the ``[benchmarks]`` extra (``pip install -e '.[benchmarks]'``; ``[dev]``
includes it); it is imported on first use, never at import.
"""

from __future__ import annotations

import contextlib
import functools
import io


def playground():
    """``mujoco_playground.registry``; ValueError saying how to install Playground otherwise."""
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            # deferred import: Playground is an optional dependency (the [benchmarks] extra)
            from mujoco_playground import registry
    except ImportError:
        raise ValueError(
            "env.id: MuJoCo Playground is not installed; pip install -e '.[benchmarks]'"
            " (or '.[dev]')"
        ) from None
    return registry


def check_id(env_id: str, known) -> None:
    """ValueError ``env.id`` unless ``env_id`` is one of ``known`` and Playground has it."""
    if env_id not in known:
        raise ValueError(f"env.id: expected one of {sorted(known)}, got {env_id!r}")
    if env_id not in playground().ALL_ENVS:
        raise ValueError(f"env.id: this Playground has no environment {env_id!r}")


@functools.cache
def load_env(env_id: str):
    """The Playground environment ``env_id`` at its default config, on ``impl = "jax"`` (one
    object per id, so that programs built on it are shared)."""
    registry = playground()
    cfg = registry.get_default_config(env_id)
    cfg.impl = "jax"
    with contextlib.redirect_stdout(io.StringIO()):
        return registry.load(env_id, config=cfg)


def episode_length(env_id: str) -> int:
    """Control steps of one of Playground's episodes of ``env_id`` (its default config's)."""
    return int(load_env(env_id)._config.episode_length)


@functools.cache
def ppo_config(env_id: str):
    """Playground's own tuned brax PPO settings for ``env_id`` (an ml_collections ConfigDict:
    ``mujoco_playground.config.dm_control_suite_params.brax_ppo_config``)."""
    playground()
    # deferred import: Playground is an optional dependency (the [benchmarks] extra)
    from mujoco_playground.config import dm_control_suite_params

    return dm_control_suite_params.brax_ppo_config(env_id)
