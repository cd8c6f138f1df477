"""The online learner of the paper: the system runs on; every H steps, estimate and update.

One update, from the learner state (simulator state x at step t, parameters theta):

    trace, x' = rollout(theta, x, t, H steps)          execute H steps (Algorithm 1, step 1)
    g         = estimator.gradient(theta, trace)       estimate (steps 2-3's direction)
    theta'    = optax update of theta with g * mask    plain SGD: theta - alpha g
    continue from x' at step t + H.

theta is (k, m) for the linear policy and any pytree for another (``problem.policy``); g and
the mask then have its structure, and every (k, m) below reads "theta's structure".

Everything is written for one seed; ``jax.vmap`` over PRNG keys runs many seeds in one call:

    learner = make_learner(estimator, optax.sgd(alpha), n_updates)
    result = jax.jit(jax.vmap(learner.run, in_axes=(0, None)))(keys, problem)

A seed whose cost or parameters stop being finite, or whose one-step cost exceeds
``problem.diverge_cost``, is marked diverged at that update and frozen there: its state no
longer changes and its costs read NaN from then on, so it can be reported and left out of means.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax

from pgsd_jax.core.problem import Problem
from pgsd_jax.core.rollout import rollout, sample_noise, trace_costs
from pgsd_jax.estimators import Estimator

Array = jax.Array


class LearnState(NamedTuple):
    """One seed's learner state: simulator state x at step t, the last control, theta (k, m),
    optimiser state, the divergence flag and step (-1 while finite), and the PRNG key."""

    x: Any
    t: Array
    u_prev: Array
    theta: Array
    opt_state: Any
    diverged: Array
    diverged_step: Array
    key: Array


class Log(NamedTuple):
    """Per update (U updates): cost (U, H) one-step costs (NaN once diverged); s (U, H, n) the
    states s_t at the start of each step; theta (U, k, m) the parameters after each update;
    info: the task's ``info(params, x)`` after each update, leaves (U, ...), or None."""

    cost: Array
    s: Array
    theta: Array
    info: Any = None


class Learner(NamedTuple):
    """init(key, problem) -> state; advance(state, problem, n) -> (state, Log of n updates);
    run(key, problem) -> Result of the learner's n_updates (one seed; vmap over keys)."""

    init: Callable[[Array, Problem], LearnState]
    advance: Callable[..., tuple[LearnState, Log]]
    run: Callable[[Array, Problem], Result]
    n_updates: int


class Result(NamedTuple):
    """A finished run of one seed (add a leading seeds axis under vmap).

    cost: (T,) one-step cost per step, T = n_updates * H (NaN after divergence)
    s: (T, n) states        theta: (k, m) final parameters     theta_hist: (U, k, m)
    diverged: () bool       diverged_step: () int, -1 if the seed never diverged
    info: the task's per-update record (dict, leaves (U, ...)), None if the task has none
    """

    cost: Array
    s: Array
    theta: Array
    theta_hist: Array
    diverged: Array
    diverged_step: Array
    info: Any = None


def all_finite(tree) -> Array:
    """() bool: every entry of every leaf is finite."""
    leaves = [jnp.all(jnp.isfinite(a)) for a in jax.tree.leaves(tree)]
    return leaves[0] if len(leaves) == 1 else jnp.all(jnp.stack(leaves))


def init_state(problem: Problem, optimizer: optax.GradientTransformation, key: Array):
    """The learner state at step 0: the task's start state and theta0."""
    k_init, k_run = jax.random.split(key)
    theta = problem.theta0
    # Strong dtypes: a weakly typed start state would change the scan carry's type (recompile).
    x = jax.tree.map(
        lambda a: jax.lax.convert_element_type(a, a.dtype),
        problem.task.init(problem.params, k_init),
    )
    return LearnState(
        x=x,
        t=jnp.zeros((), jnp.int32),
        u_prev=jnp.zeros(problem.task.m),
        theta=theta,
        opt_state=optimizer.init(theta),
        diverged=jnp.zeros((), bool),
        diverged_step=jnp.full((), -1, jnp.int32),
        key=k_run,
    )


def with_learning_rate(state: LearnState, alpha) -> LearnState:
    """``state`` with its optimiser's learning rate set to ``alpha``, for an optimiser made by
    ``optax.inject_hyperparams`` (the step size is then data: one compiled learner serves a
    whole grid of step sizes, vmapped)."""
    hyper = dict(state.opt_state.hyperparams)
    hyper["learning_rate"] = jnp.asarray(alpha, hyper["learning_rate"].dtype)
    return state._replace(opt_state=state.opt_state._replace(hyperparams=hyper))


def noise_schedule(problem: Problem, key: Array, n_updates: int) -> tuple[Array, Array]:
    """(k_init, w (n_updates, H, m)): the start-state key and the control noise that the
    learner draws from seed key ``key`` over ``n_updates`` windows (the split of
    :func:`init_state`, then :func:`window_keys` per update), for anything that must see the
    learners' noise outside the learner (controllers, the ask/tell loop)."""
    k_init, k_run = jax.random.split(key)

    def body(k, _):
        k, k_roll, _ = window_keys(k)
        return k, sample_noise(problem, k_roll, problem.H)[0]

    _, w = jax.lax.scan(body, k_run, None, length=n_updates)
    return k_init, w


def window_keys(key: Array) -> tuple[Array, Array, Array]:
    """The learner's key schedule for one update: (next key, rollout key, estimator key).

    Non-learning controllers (:mod:`pgsd_jax.learning.controllers`) follow it too, so that seed i of
    every method sees the same control noise."""
    key, k_roll, k_est = jax.random.split(key, 3)
    return key, k_roll, k_est


def update(problem: Problem, estimator: Estimator, optimizer, state: LearnState):
    """One window of H steps and one parameter update. Returns (state', (cost (H,), s (H, n)))."""
    key, k_roll, k_est = window_keys(state.key)
    args = (problem, state.theta, state.x, state.t, state.u_prev, k_roll, problem.H)
    if estimator.window is not None:
        trace, x_end, g = estimator.window(*args, estimator.sigma)
    else:
        trace, x_end = rollout(*args, estimator.sigma)
        g = estimator.gradient(problem, state.theta, trace, k_est)
    g = jax.tree.map(jnp.multiply, g, problem.mask)  # g * mask
    updates, opt_state = optimizer.update(g, state.opt_state, state.theta)
    theta = optax.apply_updates(state.theta, updates)
    costs = trace_costs(problem, trace)

    bad = ~jnp.all(jnp.isfinite(costs)) | jnp.any(costs > problem.diverge_cost) | ~all_finite(theta)
    new = LearnState(
        x=x_end,
        t=state.t + problem.H,
        u_prev=trace.u[-1],
        theta=theta,
        opt_state=opt_state,
        diverged=state.diverged,
        diverged_step=state.diverged_step,
        key=key,
    )
    stop = state.diverged | bad
    new = jax.tree.map(lambda old, fresh: jnp.where(stop, old, fresh), state, new)
    new = new._replace(
        diverged=stop,
        diverged_step=jnp.where(bad & ~state.diverged, state.t, state.diverged_step),
    )
    return new, (jnp.where(stop, jnp.nan, costs), trace.s[:-1])


def make_learner(
    estimator: Estimator, optimizer: optax.GradientTransformation, n_updates: int
) -> Learner:
    """The learner for one seed, to be vmapped over keys. n_updates: updates per run."""

    def init(key, problem):
        return init_state(problem, optimizer, key)

    def advance(state, problem, n: int):
        task = problem.task

        def body(state, _):
            state, (cost, s) = update(problem, estimator, optimizer, state)
            info = None if task.info is None else task.info(problem.params, state.x)
            return state, Log(cost, s, state.theta, info)

        return jax.lax.scan(body, state, None, length=n)

    def run(key, problem):
        state, log = advance(init(key, problem), problem, n_updates)
        return finish(state, log)

    return Learner(init, advance, run, n_updates)


def finish(state: LearnState, log: Log) -> Result:
    """Flatten a per-update log into a :class:`Result` (any leading seed axes are kept)."""
    return Result(
        cost=log.cost.reshape(*log.cost.shape[:-2], -1),
        s=log.s.reshape(*log.s.shape[:-3], -1, log.s.shape[-1]),
        theta=state.theta,
        theta_hist=log.theta,
        diverged=state.diverged,
        diverged_step=state.diverged_step,
        info=log.info,
    )
