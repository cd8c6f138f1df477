"""How finite and how noisy the exact gradient through the contacts is, next to PGSD's.

For windows of H steps sampled along a run of fixed parameters theta (the PD controller by
default), starting states x_w, and K control-noise draws per window (common random numbers:
draw i is the same for both estimators):

    g_e[w, i] = exact gradient (forward mode through MJX) of window w under draw i, (k, m)
    g_p[w, i] = PGSD's estimate on the same trace, (k, m)

reported per window w (masked entries only, as the learner uses them):

    finite      fraction of draws whose exact gradient is finite
    rel_noise   || std_i g[w, i] || / || mean_i g[w, i] ||     (1 = noise as large as signal)
    cosine      cos(mean_i g_e[w, i], mean_i g_p[w, i])
    fd_error    | <H g_e, d> - (J(theta + h d) - J(theta - h d)) / 2h | / | that difference |
                for a random unit direction d in parameter space, draw 0 (is the exact gradient
                the derivative of the simulated cost at the scale h?)

Generic in the Problem; the car is where it matters (contacts). Everything is one jitted call.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pgsd_jax.core.rollout import replay_cost, rollout
from pgsd_jax.estimators.exact import exact_gradient
from pgsd_jax.estimators.pgsd import pgsd_gradient


class GradientStats(NamedTuple):
    """Per window (W windows; :func:`measure` adds a leading seeds axis): finite (W,),
    rel_noise_exact (W,), rel_noise_pgsd (W,), cosine (W,), fd_error (W,); and the norms
    (W, K) of each estimator's gradients."""

    finite: np.ndarray
    rel_noise_exact: np.ndarray
    rel_noise_pgsd: np.ndarray
    cosine: np.ndarray
    fd_error: np.ndarray
    norm_exact: np.ndarray
    norm_pgsd: np.ndarray


def window_starts(problem, theta, key, n_windows: int, every: int):
    """Simulator states, steps and last controls at the start of n_windows windows spaced
    ``every`` steps apart (a multiple of H) along one run of theta. Returns (x, t, u_prev)
    with a leading axis n_windows."""
    k_init, k_run = jax.random.split(key)
    x = problem.task.init(problem.params, k_init)
    t, u_prev = jnp.zeros((), jnp.int32), jnp.zeros(problem.task.m)

    def body(carry, k):
        x, t, u_prev = carry
        trace, x_end = rollout(problem, theta, x, t, u_prev, k, every)
        return (x_end, t + every, trace.u[-1]), (x, t, u_prev)

    keys = jax.random.split(k_run, n_windows)
    return jax.lax.scan(body, (x, t, u_prev), keys)[1]


def _masked_norm(g, mask):
    return jnp.sqrt(jnp.sum((g * mask) ** 2, axis=(-2, -1)))


def measure(problem, theta, keys, n_windows: int = 8, every: int = 100, draws: int = 8,
            h: float = 1e-2) -> GradientStats:  # fmt: skip
    """The statistics of the module docstring for runs of theta (k, m), one per key (S keys):
    every field gets a leading seeds axis S. One jitted call."""
    one = functools.partial(_measure, n_windows=n_windows, every=every, draws=draws, h=h)
    out = jax.jit(jax.vmap(one, (None, None, 0)))(problem, theta, keys)
    return jax.tree.map(np.asarray, jax.device_get(out))


def _measure(problem, theta, key, n_windows, every, draws, h) -> GradientStats:
    k_starts, k_draws, k_dir = jax.random.split(key, 3)
    xs, ts, ups = window_starts(problem, theta, k_starts, n_windows, every)
    mask = problem.mask

    def one_draw(x, t, u_prev, k):
        trace, _ = rollout(problem, theta, x, t, u_prev, k, problem.H)
        g_e = exact_gradient(problem, theta, trace, "auto")
        g_p = pgsd_gradient(problem.S, problem.cost, problem.cost_params, trace)
        return g_e * mask, g_p * mask, trace

    def one_window(x, t, u_prev, k, k_d):
        g_e, g_p, traces = jax.vmap(one_draw, (None, None, None, 0))(
            x, t, u_prev, jax.random.split(k, draws)
        )
        trace0 = jax.tree.map(lambda a: a[0], traces)
        d = jax.random.normal(k_d, theta.shape) * mask
        d = d / jnp.linalg.norm(d)
        fd = (replay_cost(problem, theta + h * d, trace0)
              - replay_cost(problem, theta - h * d, trace0)) / (2 * h)  # fmt: skip
        ad = problem.H * jnp.sum(g_e[0] * d)
        return g_e, g_p, jnp.abs(ad - fd) / jnp.abs(fd)

    keys = jax.random.split(k_draws, n_windows)
    dirs = jax.random.split(k_dir, n_windows)
    g_e, g_p, fd_err = jax.vmap(one_window)(xs, ts, ups, keys, dirs)
    finite = jnp.all(jnp.isfinite(g_e), axis=(-2, -1))

    def rel_noise(g):
        return _masked_norm(jnp.std(g, axis=1, ddof=1), mask) / _masked_norm(g.mean(1), mask)

    e_mean, p_mean = g_e.mean(1), g_p.mean(1)
    cosine = jnp.sum(e_mean * p_mean, axis=(-2, -1)) / (
        _masked_norm(e_mean, mask) * _masked_norm(p_mean, mask)
    )
    return GradientStats(
        finite.mean(1), rel_noise(g_e), rel_noise(g_p), cosine, fd_err,
        _masked_norm(g_e, mask), _masked_norm(g_p, mask),
    )  # fmt: skip
