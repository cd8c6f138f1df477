"""Fixed parameters run without learning: the evaluation passes of an experiment.

For each seed, from the task's start state (its own key) and with the learners' noise model,

    cost_t = C(s_t, u_t),  u_t = pi_theta(phi(s_t, t)) + w_t,   t = 0 .. steps-1,

with theta fixed. Shapes: theta (seeds, k, m) (or a pytree with that leading axis), keys
(seeds, 2), costs (seeds, steps), states (seeds, steps + 1, n).

A task that can terminate (``Task.episode.terminated``: the Gymnasium pendulums) is scored as
its episode is: the step that reaches the first terminal state s_j counts, and every step after
it reads the constant ``episode.dead_cost``, as the learner logs a masked step (the states run
on: the physics past the fall is not the task's). Without it a fallen pendulum's pass scored
the angle it reached lying down.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from pgsd_jax.core.problem import Problem
from pgsd_jax.core.rollout import rollout, sample_noise, trace_costs
from pgsd_jax.learning import shard
from pgsd_jax.learning.seeds import over_seeds


def _evaluate_one(x, problem: Problem, steps: int):
    """One seed's evaluation run: x = (theta (k, m), key) -> (costs (steps,), states)."""
    theta, key = x
    k_init, k_noise = jax.random.split(key)
    x0 = problem.task.init(problem.params, k_init)
    zero = jnp.zeros((), jnp.int32)
    trace, _ = rollout(problem, theta, x0, zero, jnp.zeros(problem.task.m), k_noise, steps)
    return after_termination(problem, trace_costs(problem, trace), trace.s), trace.s


def after_termination(problem: Problem, cost, s):
    """One pass's one-step costs (steps,) with every step after the first terminal state of s
    (steps + 1, n) (from s_1 on) read as ``episode.dead_cost`` (module docstring); unchanged
    where the task cannot terminate."""
    episode = problem.task.episode
    if episode is None or episode.terminated is None:
        return cost
    term = jax.vmap(episode.terminated, (None, 0))(problem.params, s[1:]).astype(jnp.int32)
    after = jnp.cumsum(term) - term > 0  # a terminal state earlier than this step's
    return jnp.where(after, jnp.asarray(episode.dead_cost, cost.dtype), cost)


@functools.partial(jax.jit, static_argnums=3)
def evaluate_steps(problem: Problem, theta, keys, steps: int):
    """Run fixed parameters for ``steps`` steps from each seed's start (no learning).

    theta: (seeds, k, m). Returns (one-step costs (seeds, steps), states (seeds, steps+1, n)).
    """
    return over_seeds(_evaluate_one)((theta, keys), problem, steps)


def evaluate(problem: Problem, theta, keys, steps: int):
    """:func:`evaluate_steps` with the cost averaged over the steps: (cost (seeds,), states)."""
    cost, s = evaluate_steps(problem, theta, keys, steps)
    return jnp.mean(cost, axis=-1), s


@functools.partial(jax.jit, static_argnums=(1, 4))
def evaluate_controller_steps(problem: Problem, controller, gains, keys, steps: int):
    """:func:`evaluate_steps` for a controller: the same start states and noise, the plan's
    gains. Returns (one-step costs (seeds, steps), states (seeds, steps+1, n))."""

    def one(key):
        k_init, k_noise = jax.random.split(key)
        x0 = problem.task.init(problem.params, k_init)
        w, _ = sample_noise(problem, k_noise, steps)
        cost, s, _ = controller.run(problem, gains, x0, jnp.zeros((), jnp.int32), w)
        return after_termination(problem, cost, s), s

    return jax.vmap(one)(keys)


@jax.jit
def _positions(problem: Problem, s):
    pos = jax.vmap(problem.task.position, (None, 0, 0))
    return jax.vmap(lambda s: pos(problem.params, s, jnp.arange(s.shape[0])))(s)


def positions(problem: Problem, s):
    """The task's 2-D positions of states s (..., T, n) from step 0 -> (..., T, 2), or None."""
    if problem.task.position is None:
        return None
    s = np.asarray(s)
    flat = s.reshape(-1, *s.shape[-2:])
    return np.asarray(_positions(problem, flat)).reshape(*s.shape[:-1], 2)


def evaluate_seeds(problem: Problem, theta, keys, steps: int, mesh=None, per_step=False):
    """:func:`evaluate` as numpy arrays, its seed axis sharded over ``mesh`` when given.

    theta: (seeds, k, m), keys: (seeds, 2) -> (cost (seeds,), states (seeds, steps+1, n));
    ``per_step``: the one-step costs (seeds, steps) instead of their mean.
    The mean over steps is taken on the host, per seed, so that it does not depend on how many
    seeds share a device (XLA's reductions are vectorised differently for other batch sizes,
    which moved the last bit between 1 and 2 devices)."""
    if mesh is None:
        cost, s = jax.device_get(evaluate_steps(problem, theta, keys, steps))
    else:
        args = shard.put(mesh, (theta, keys))
        out = _evaluate_sharded(shard.replicate(mesh, problem), *args, steps, mesh)
        cost, s = shard.get(out, len(keys))
    return (np.asarray(cost) if per_step else np.mean(cost, axis=-1)), s


@functools.partial(jax.jit, static_argnums=(3, 4))
def _evaluate_sharded(problem: Problem, theta, keys, steps: int, mesh):
    """:func:`evaluate_steps` with each device running its own seeds (:func:`over_seeds`)."""
    return over_seeds(_evaluate_one, mesh=mesh)((theta, keys), problem, steps)
