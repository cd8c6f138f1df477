"""A task linearised along its reference: the time-varying linear model x_{t+1} ~ A_t x_t + B_t u_t.

The task must observe its whole simulator state (s = flattened x), so the reference s*_t is a
simulator state x*_t. Along it, for t = t0..t0+T-1:

    u*_t = argmin_u |f(x*_t, u) - x*_{t+1}|^2          nominal control (Gauss-Newton steps)
    A_t = df/dx, B_t = df/du at (x*_t, u*_t)           by jax.jacfwd
    c_t = f(x*_t, u*_t) - x*_{t+1}                     what the nominal control misses

so the deviation e_t = x_t - x*_t evolves as e_{t+1} ~ A_t e_t + B_t (u_t - u*_t) + c_t. The LQR
controller (:mod:`pgsd_jax.learning.lqr`) plans on it; the ``model`` estimator's
``kind = "linearized"`` (:mod:`pgsd_jax.estimators.model`) differentiates it in place of the
simulator.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.flatten_util import ravel_pytree

from pgsd_jax.core.problem import Problem

Array = jax.Array


class Linearization(NamedTuple):
    """The task along its reference: A (T, n, n), B (T, n, m), c (T, n), u_nom (T, m),
    s_ref (T+1, n), t (T+1,)."""

    A: Array
    B: Array
    c: Array
    u_nom: Array
    s_ref: Array
    t: Array


def check_full_state(problem: Problem, what: str = "method.lqr") -> None:
    """ValueError unless the task observes its whole simulator state (s = flattened x)."""
    task = problem.task
    x0 = task.init(problem.params, jax.random.PRNGKey(0))
    flat, unravel = ravel_pytree(x0)
    if flat.shape != (task.n,) or not jnp.issubdtype(flat.dtype, jnp.floating):
        raise ValueError(
            f"{what}: needs a task whose state s is its whole simulator state; task "
            f"{task.name!r} has n = {task.n} but a simulator state of {flat.size} numbers"
        )
    probe = flat + jnp.arange(1, flat.size + 1, dtype=flat.dtype) * 0.01
    s = task.observe(problem.params, unravel(probe), jnp.int32(0))
    if not bool(jnp.allclose(s, probe, atol=1e-6)):
        raise ValueError(
            f"{what}: needs observe(x) = flattened x (the whole simulator state); task "
            f"{task.name!r} observes something else"
        )


def linearize(problem: Problem, T: int, newton_steps: int = 2, t0=0) -> Linearization:
    """Linearise the simulator along the reference for steps t0..t0+T-1 (module docstring).

    T: horizon (>= 1); t0: first step (an int or a traced () int). Returns a
    :class:`Linearization`. Noise-free (w = 0)."""
    task, params = problem.task, problem.params
    x0 = task.init(params, jax.random.PRNGKey(0))
    _, unravel = ravel_pytree(x0)
    t = t0 + jnp.arange(T + 1)
    s_ref = jax.vmap(task.reference, (None, 0))(params, t).astype(ravel_pytree(x0)[0].dtype)

    def f(x, u):
        y = ravel_pytree(task.step(params, unravel(x), u))[0]
        return y, y

    jac = jax.jacfwd(f, argnums=(0, 1), has_aux=True)

    def one(x, x_next):
        # Gauss-Newton on |f(x, u) - x_next|^2 from u = 0; one compiled body (MJX compiles
        # slowly), the last pass only evaluates A, B, c at the final u.
        def body(i, carry):
            u, _, _, _ = carry
            (A, B), y = jac(x, u)
            c = y - x_next
            step = jnp.linalg.solve(B.T @ B, B.T @ c)
            return jnp.where(i < newton_steps, u - step, u), A, B, c

        n, m = x.shape[0], task.m
        init = (jnp.zeros(m, x.dtype), jnp.zeros((n, n), x.dtype), jnp.zeros((n, m), x.dtype))
        u, A, B, c = jax.lax.fori_loop(0, newton_steps + 1, body, init + (jnp.zeros_like(x),))
        return A, B, c, u

    # A scan, not a vmap: the same numbers, and MJX's Jacobian compiles faster unbatched.
    _, (A, B, c, u_nom) = jax.lax.scan(
        lambda _, xs: (None, one(*xs)), None, (s_ref[:-1], s_ref[1:])
    )
    return Linearization(A, B, c, u_nom, s_ref, t)
