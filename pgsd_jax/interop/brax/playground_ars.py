"""brax ARS on a MuJoCo Playground environment, scored by Playground's own episode return: the
second model-free peer on Playground's control suite, beside PPO (:mod:`.playground`).

Playground publishes no ARS settings, so the run is ``ars.train`` at brax's own defaults
(brax 0.14.2: 60 directions, the top 20 kept, step size 0.015, exploration noise 0.025, no
observation normalisation, brax's linear policy a = obs W from W = 0) with
``wrap_env_fn=mujoco_playground.wrapper.wrap_for_brax_training`` (as Playground wraps its envs
for PPO), ``num_timesteps`` and ``num_evals`` set; what the caller overrides is returned as run.
ARS's actions are not squashed: Playground's envs pass them to MuJoCo, which clamps each
control to its ``ctrlrange``.

Environment steps are brax's count: one ARS epoch runs 2 D episodes (each direction and its
antithesis) of L = episode_length steps and counts the steps each episode was active, so
without terminations (Playground's control suite has none) an epoch is 2 D L steps (2 * 60 *
1000 = 120,000 at the defaults) and a budget of N steps runs

    steps_run = ceil(N / (2 D L)) * 2 D L.

brax's ARS evaluates after training epochs only: its ``num_evals`` evaluations (brax's
Evaluator, ``num_eval_envs`` episodes of L steps from fresh resets, the deterministic linear
policy) fall at the first epoch past each of N - (num_evals - 1 - i) * (N // num_evals),
i = 0 .. num_evals - 1; there is no step-0 point (W = 0 is not PGSD's start anyway).
"""

from __future__ import annotations

import functools
import inspect
import math
import time
from collections.abc import Callable, Mapping
from typing import NamedTuple

import jax
import numpy as np

from pgsd_jax.interop.brax.compat import brax_jax_compat, brax_training
from pgsd_jax.interop.brax.playground import (
    PlaygroundRun,
    finish,
    plain,
    playground_wrapper,
    recorder,
)
from pgsd_jax.interop.brax.train import ars_epoch_steps

SET_HERE = (
    "environment", "wrap_env", "wrap_env_fn", "num_timesteps", "num_evals", "num_eval_envs",
    "seed", "network_factory", "progress_fn", "eval_env", "randomization_fn",
)  # fmt: skip
"""``ars.train`` arguments this module sets itself: not overridable."""
COUNTS = ("number_of_directions", "top_directions", "episode_length", "action_repeat")
"""Settings that must be positive integers (they size the epoch)."""


@functools.cache
def _defaults() -> dict:
    spec = inspect.signature(brax_training().ars.train).parameters
    return {k: p.default for k, p in spec.items() if k not in SET_HERE}


def ars_settings(num_timesteps: int, *, num_evals: int, overrides: Mapping | None = None) -> dict:
    """The ``ars.train`` keyword arguments of a run: brax's defaults (module docstring) with
    ``num_timesteps``, ``num_evals`` and ``overrides`` applied (JSON-able). Checks the names
    against ``ars.train``'s and the counts; compiles nothing. ValueError naming the setting."""
    for field, value in (("num_timesteps", num_timesteps), ("num_evals", num_evals)):
        if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
            raise ValueError(f"{field}: expected a positive integer, got {value!r}")
    overrides = dict(overrides or {})
    unknown = sorted(set(overrides) - set(_defaults()))
    if unknown:
        raise ValueError(
            f"{unknown[0]}: not a setting of brax's ars.train this run can change "
            f"(expected one of {sorted(_defaults())})"
        )
    ars = {**_defaults(), **overrides}
    ars.update(num_timesteps=int(num_timesteps), num_evals=int(num_evals))
    for field in COUNTS:
        value = ars[field]
        if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
            raise ValueError(f"{field}: expected a positive integer, got {value!r}")
    for field, least in (("step_size", 0.0), ("exploration_noise_std", None)):
        value = ars[field]
        number = not isinstance(value, bool) and isinstance(value, int | float)
        if not number or not (value >= least if least is not None else value > 0):
            expected = "a number >= 0 (0: W stays 0)" if least is not None else "a positive number"
            raise ValueError(f"{field}: expected {expected}, got {value!r}")
    if (2 * ars["number_of_directions"]) % jax.local_device_count():
        raise ValueError(
            f"number_of_directions: expected 2 x it to be a multiple of the "
            f"{jax.local_device_count()} devices brax splits the envs over, got "
            f"{ars['number_of_directions']}"
        )
    return plain(ars)


class ArsSchedule(NamedTuple):
    """What brax's ARS runs for a budget without terminations (module docstring): epochs of
    ``per_epoch`` = 2 D L env steps, ``epochs`` of them, ``steps_run`` = epochs * per_epoch."""

    per_epoch: int
    epochs: int
    steps_run: int


def ars_schedule(ars: Mapping) -> ArsSchedule:
    """The :class:`ArsSchedule` of ``ars.train`` keyword arguments ``ars`` (as
    :func:`ars_settings` returns them), by brax 0.14.2's arithmetic."""
    per_epoch = ars_epoch_steps(
        ars["number_of_directions"], ars["episode_length"], ars["action_repeat"]
    )
    epochs = math.ceil(int(ars["num_timesteps"]) / per_epoch)
    return ArsSchedule(per_epoch, epochs, epochs * per_epoch)


def run_playground_ars(
    env,
    seed: int,
    num_timesteps: int,
    *,
    num_evals: int,
    num_eval_envs: int = 128,
    progress_fn: Callable[[int, dict], None] | None = None,
    **overrides,
) -> PlaygroundRun:
    """brax ARS on the Playground env ``env`` (a ``mujoco_playground`` MjxEnv) for
    ``num_timesteps`` environment steps (brax runs :func:`ars_schedule`'s ``steps_run``), seed
    ``seed``, ``num_evals`` evaluations of ``num_eval_envs`` episodes after training epochs
    (module docstring). overrides: ``ars.train`` settings changed from brax's defaults.
    progress_fn(steps, metrics) at each evaluation gets brax's metrics. Returns a
    :class:`~pgsd_jax.interop.brax.playground.PlaygroundRun` (arrays (num_evals,); settings:
    ``ars``, seed, num_eval_envs; params: brax's (normalizer, W (obs, m)))."""
    ars = ars_settings(num_timesteps, num_evals=num_evals, overrides=overrides)
    if isinstance(num_eval_envs, bool) or not isinstance(num_eval_envs, int) or num_eval_envs < 1:
        raise ValueError(f"num_eval_envs: expected a positive integer, got {num_eval_envs!r}")
    points, metrics, record = recorder(progress_fn)
    start = time.perf_counter()
    with brax_jax_compat():
        _, params, _ = brax_training().ars.train(
            environment=env,
            **ars,
            seed=seed,
            wrap_env_fn=playground_wrapper(),
            num_eval_envs=num_eval_envs,
            progress_fn=record,
        )
    used = {"ars": ars, "seed": int(seed), "num_eval_envs": int(num_eval_envs)}
    return finish(points, metrics, time.perf_counter() - start, used, params)
