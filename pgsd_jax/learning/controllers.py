"""Non-learning controllers that run beside the learners in an experiment (``--methods lqr``).

A :class:`Controller` is planned once from the model (outside the seed vmap), then executed on
the noisy system for every seed. It sees exactly the noise the learners see: the same start state
and, window by window, the control noise the learner's key schedule (``learn.window_keys``)
draws, so costs compare under common random numbers. Its results carry the learners' keys
(``pgsd_jax.experiments.experiment``); its ``theta`` is the plan itself.

    controller = make("lqr", extra_R=0.0)
    gains = controller.plan(problem, steps)                  # once
    cost, s = jax.vmap(lambda key: execute(problem, controller, gains, key, n_updates))(keys)
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax

from pgsd_jax.core.problem import Problem
from pgsd_jax.learning import lqr
from pgsd_jax.learning.learn import init_state, noise_schedule

Array = jax.Array


class Controller(NamedTuple):
    """plan(problem, T) -> gains (a pytree) covering steps 0..T-1, computed once from the model;
    run(problem, gains, x0, t0, w (T, m)) -> (one-step costs (T,), s (T+1, n), u (T, m));
    n_params(gains) -> int; theta(gains) -> an array of the plan's parameters."""

    name: str
    plan: Callable[[Problem, int], Any]
    run: Callable[..., tuple[Array, Array, Array]]
    n_params: Callable[[Any], int]
    theta: Callable[[Any], Array]


def lqr_controller(extra_R: float = 0.0, horizon: int | None = None) -> Controller:
    """Time-varying LQR along the reference (:mod:`pgsd_jax.learning.lqr`).

    extra_R: diagonal control weight added to the learners' own cost (>= 0; 0 keeps the cost
    exactly the learners'); horizon: steps the gains cover (default: the run's steps; it must
    cover the run). Its theta is (T, n + 1, m): per step, rows K_t^T then u_ff_t, i.e. an
    affine policy u_t = theta_t^T (s_t - s*_t, 1)."""
    if isinstance(extra_R, bool) or not isinstance(extra_R, int | float) or extra_R < 0:
        raise ValueError(f"method.lqr.extra_R: expected a number >= 0, got {extra_R!r}")
    if horizon is not None and (
        isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 1
    ):
        raise ValueError(f"method.lqr.horizon: expected a positive integer, got {horizon!r}")

    def plan(problem, steps):
        if horizon is not None and horizon < steps:
            raise ValueError(
                f"method.lqr.horizon: the gains must cover the run's {steps} steps "
                f"(the reference it tracks), got horizon {horizon}"
            )
        lqr.check_full_state(problem)
        gains = jax.jit(lqr.plan, static_argnums=1)(problem, horizon or steps, extra_R)
        if not all(bool(jnp.all(jnp.isfinite(a))) for a in gains):
            raise ValueError(
                "method.lqr: the Riccati recursion is singular (R + B^T P B not invertible); "
                "set method.lqr.extra_R > 0"
            )
        return gains

    def theta(gains):
        return jnp.concatenate([jnp.swapaxes(gains.K, 1, 2), gains.u_ff[:, None, :]], axis=1)

    return Controller("lqr", plan, lqr.run, lqr.n_params, theta)


def _registry() -> dict[str, Callable[..., Controller]]:
    return {"lqr": lqr_controller}


def names() -> list[str]:
    """The registered controller names."""
    return sorted(_registry())


def make(name: str, **options) -> Controller:
    """Build the controller ``name``; ValueError on unknown names or options."""
    registry = _registry()
    if name not in registry:
        raise ValueError(f"method: unknown controller {name!r}; expected one of {names()}")
    factory = registry[name]
    allowed = list(inspect.signature(factory).parameters)
    unknown = sorted(set(options) - set(allowed))
    if unknown:
        raise ValueError(f"method.{name}: unknown option(s) {unknown}; {name} takes {allowed}")
    return factory(**options)


def learner_noise(problem: Problem, key: Array, n_updates: int):
    """The start state and control noise a learner with this seed key sees over n_updates
    windows: (x0, w (n_updates * H, m)). Mirrors learn.init_state and learn.update."""
    _, w = noise_schedule(problem, key, n_updates)
    x0 = init_state(problem, optax.identity(), key).x  # the learner's start state, its dtypes
    return x0, w.reshape(-1, problem.task.m)


def execute(problem: Problem, controller: Controller, gains, key: Array, n_updates: int):
    """One seed of a controller over n_updates windows of H steps with the learner's noise.

    Returns (one-step costs (n_updates * H,), states s_t at the start of each step (T, n))."""
    x0, w = learner_noise(problem, key, n_updates)
    cost, s, _ = controller.run(problem, gains, x0, jnp.zeros((), jnp.int32), w)
    return cost, s[:-1]
