"""The exact estimator is (1/H) dJ/dtheta: checked against central finite differences in float64."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import fd_gradient

from pgsd_jax import estimators
from pgsd_jax.core.rollout import replay_closed_loop, replay_jacobians, rollout, trace_costs
from pgsd_jax.estimators.exact import (
    closed_loop_jacobians,
    exact_gradient,
    step_jacobians_to_closed_loop,
)


def _check(
    problem,
    steps_before: int,
    key: int,
    modes=("per_step", "replay", "forward"),
    full=True,
    physics=None,
):
    """problem's exact gradient of one window against central differences of the window's
    cost. ``physics``: the problem whose rollouts draw the window and execute it again for the
    differences (default: problem itself; e.g. the same task on MuJoCo C, independent of MJX)."""
    source = problem if physics is None else physics
    theta = problem.theta0 + 0.2 * jax.random.normal(
        jax.random.PRNGKey(key), problem.theta0.shape, problem.theta0.dtype
    )
    x0 = source.task.init(source.params, None)
    m = problem.task.m
    zero = jnp.zeros(m, theta.dtype)
    # Drive to the window's start (in windows of H when steps_before is a multiple of H: one
    # compiled rollout for the drive and the window), then the window itself.
    roll = jax.jit(rollout, static_argnums=6)
    x, t, u_prev = x0, 0, zero
    chunk = problem.H if steps_before % problem.H == 0 else steps_before
    for i in range(steps_before // chunk):
        drive, x = roll(
            source, theta, x, jnp.int32(t), u_prev, jax.random.PRNGKey(key + 10 + i), chunk
        )
        t, u_prev = t + chunk, drive.u[-1]
    trace_key = jax.random.PRNGKey(key + 2)
    trace, _ = roll(source, theta, x, jnp.int32(steps_before), u_prev, trace_key, problem.H)
    assert trace.s.dtype == jnp.float64
    costs = jax.jit(trace_costs)

    def window_cost(theta):  # the window executed again: same start, same noise
        tr, _ = roll(source, theta, x, jnp.int32(steps_before), u_prev, trace_key, problem.H)
        return float(jnp.sum(costs(source, tr)))

    np.testing.assert_allclose(window_cost(theta), np.sum(costs(source, trace)), rtol=1e-12)
    fd = fd_gradient(window_cost, theta, problem.H)
    assert np.abs(fd).max() > 0
    for mode in modes:
        g = np.asarray(jax.jit(exact_gradient, static_argnums=3)(problem, theta, trace, mode))
        # Central differences (h = 1e-6, float64) err in absolute terms, on the scale of the
        # largest entry: 5e-9 of it measured on an entry of the arm 500 times smaller.
        np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-8 * np.abs(fd).max(), err_msg=mode)
    if not full:
        return
    # The full closed-loop Jacobians, composed from per-step ones, equal the replayed jacfwd.
    composed = jax.jit(lambda p, th, tr: step_jacobians_to_closed_loop(replay_jacobians(p, th, tr)))
    replayed = jax.jit(closed_loop_jacobians)(problem, theta, trace)
    for a, b in zip(composed(problem, theta, trace), replayed, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12)
    # ... and so do the ones carried forward as tangents (mode "forward").
    carried = jax.jit(replay_closed_loop)(problem, theta, trace)
    for a, b in zip(carried, replayed, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12)
    # The learner's fused pass gives the same trace and gradient as rollout + gradient.
    for mode in ("auto", "forward"):
        est = estimators.make("exact", mode=mode)
        trace2, _, g2 = jax.jit(est.window, static_argnums=(6, 7))(
            problem,
            theta,
            trace.x0,
            trace.t[0],
            trace.u_prev,
            jax.random.PRNGKey(key + 2),
            problem.H,
            0.0,
        )
        np.testing.assert_array_equal(trace2.s, trace.s)
        np.testing.assert_allclose(g2, fd, rtol=1e-6, atol=1e-9 * np.abs(fd).max(), err_msg=mode)


def test_exact_gradient_matches_finite_differences_on_the_linear_system():
    import pgsd_jax.envs.linear as linear

    with jax.enable_x64(True):
        problem = linear.build(linear.Config())
        # A control cost makes the closed-loop control terms (d u_tau / d u_t) matter too.
        problem = problem.replace(
            cost_params={"Q": jnp.array([1.0, 2.0]), "R": jnp.array([0.3, 0.1])}
        )
        _check(problem, steps_before=13, key=0)


@pytest.mark.slow
def test_exact_gradient_matches_finite_differences_through_the_mjx_arm():
    import pgsd_jax.envs.arm as arm

    with jax.enable_x64(True):
        problem, native = (arm.build(arm.Config(backend=b)) for b in ("mjx", "native"))
        assert problem.params.model.body_mass.dtype == jnp.float64
        cost_params = {"Q": jnp.array([1.0, 1.0, 0.1, 0.1]), "R": jnp.array([1e-3, 1e-3])}
        problem, native = (p.replace(cost_params=cost_params) for p in (problem, native))
        # per_step is what "auto" runs on MJX; "forward" (H m tangents through JAX's forward
        # mode) is checked against central differences on the linear system above and, through
        # native MuJoCo's differences, against per_step on the Ant (tests/test_native.py): on
        # the float64 MJX arm its compile added 6 s to the suite. The window and the central
        # differences run on MuJoCo C (float64, independent of MJX, no physics to compile).
        _check(problem, steps_before=35, key=4, modes=("per_step",), full=False, physics=native)
