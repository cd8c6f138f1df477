"""The trace API: the gradient of a hand loop of Algorithm 1 and the jitted learner's update;
clear errors on bad windows; a NaN never reaches theta."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from conftest import algorithm1_gradient

from pgsd_jax.core import costs
from pgsd_jax.core.rollout import rollout
from pgsd_jax.estimators import pgsd as pgsd_est
from pgsd_jax.interop.trace_api import TraceUpdater
from pgsd_jax.learning.learn import init_state, update


def _updater(problem, alpha=0.05, **kw):
    return TraceUpdater(
        problem.S, optax.sgd(alpha), cost=problem.cost, cost_params=problem.cost_params, **kw
    )


def _window(trace):
    return (trace.s, trace.u, trace.phi, trace.ref)


@pytest.fixture(scope="module")
def linear_trace(linear_problem):
    """A real executed window of the linear system, starting at step 37 with a nonzero u_prev."""
    theta = linear_problem.theta0 + 0.1
    x0 = linear_problem.task.init(linear_problem.params, None)
    trace, _ = rollout(
        linear_problem, theta, x0, jnp.int32(37), jnp.array([0.3, -0.2]), jax.random.PRNGKey(1), 5
    )
    return theta, trace


def test_gradient_and_update_equal_a_hand_loop_of_algorithm_1(linear_problem, linear_trace):
    theta, trace = linear_trace
    upd = _updater(linear_problem)
    out = upd.update(theta, upd.init(theta), *_window(trace), t0=37, u_prev=trace.u_prev)
    cp = linear_problem.cost_params
    Q, R = np.asarray(cp["Q"]), np.asarray(cp["R"])
    hand = algorithm1_gradient(
        linear_problem.S, lambda t: Q, lambda t: R, trace.s, trace.ref, trace.u, trace.phi,
        t=37 + np.arange(6),
    )  # fmt: skip
    assert np.abs(hand).max() > 1e-3  # a real, nonzero gradient
    np.testing.assert_allclose(out.g, hand, rtol=1e-5, atol=1e-6 * np.abs(hand).max())
    np.testing.assert_allclose(out.theta, theta - 0.05 * hand, rtol=1e-6, atol=1e-8)


def test_update_equals_one_step_of_the_jitted_learner(linear_problem):
    opt = optax.adam(0.01)  # a stateful optimiser: its state must be carried the same way
    est = pgsd_est.pgsd()
    state = init_state(linear_problem, opt, jax.random.PRNGKey(3))
    upd = TraceUpdater(
        linear_problem.S, opt, cost=linear_problem.cost, cost_params=linear_problem.cost_params
    )
    theta, opt_state = state.theta, upd.init(state.theta)
    for i in range(3):
        # The learner's own window: rollout with the key learn.update splits off.
        _, k_roll, _ = jax.random.split(state.key, 3)
        trace, _ = rollout(
            linear_problem, state.theta, state.x, state.t, state.u_prev, k_roll, linear_problem.H
        )
        state, (cost, _) = update(linear_problem, est, opt, state)
        out = upd.update(theta, opt_state, *_window(trace), t0=5 * i, u_prev=trace.u_prev)
        theta, opt_state = out.theta, out.opt_state
        np.testing.assert_allclose(out.theta, state.theta, rtol=1e-6, atol=1e-8)
        np.testing.assert_allclose(out.costs, cost, rtol=1e-6)


def test_time_varying_weights_are_read_at_t0():
    # Q alternates between two rows: the step index matters, so t0 must be used.
    Q = np.array([[1.0, 0.0], [0.0, 3.0]])
    R = np.array([0.1, 0.1])
    upd = TraceUpdater(np.eye(2), optax.sgd(1.0), Q=Q, R=R)
    rng = np.random.default_rng(0)
    s, u, phi = rng.normal(size=(4, 2)), rng.normal(size=(3, 2)), rng.normal(size=(3, 3))
    theta = np.zeros((3, 2))
    for t0 in (0, 1, 6):
        g = upd.update(theta, upd.init(theta), s, u, phi, t0=t0).g
        hand = algorithm1_gradient(
            np.eye(2), lambda t: Q[t % 2], lambda t: R, s, np.zeros_like(s), u, phi,
            t=t0 + np.arange(4),
        )  # fmt: skip
        np.testing.assert_allclose(g, hand, rtol=1e-5, atol=1e-6, err_msg=f"t0={t0}")
    g0 = upd.update(theta, upd.init(theta), s, u, phi, t0=0).g
    g1 = upd.update(theta, upd.init(theta), s, u, phi, t0=1).g
    assert not np.allclose(g0, g1)


def test_a_cost_of_the_state_itself_needs_no_references():
    upd = TraceUpdater([[1.0], [-1.0]], optax.sgd(1.0), cost=costs.l1(), cost_params={"W": [1, 2]})
    s = np.array([[0.0, 0.0], [1.0, -1.0], [-2.0, 0.5]])
    u, phi = np.array([[0.1], [0.2]]), np.array([[1.0], [2.0]])
    g = upd.update(np.zeros((1, 1)), upd.init(np.zeros((1, 1))), s, u, phi).g
    # By hand: grad_s C = W sign(s) per state; grad_u_t = S^T sum_{t'>t}; g = 1/H sum phi grad_u.
    gs = np.array([1, 2]) * np.sign(s[1:])
    S = np.array([[1.0], [-1.0]])
    grad_u = np.array([(gs[0] + gs[1]) @ S, gs[1] @ S])
    np.testing.assert_allclose(g, (phi.T @ grad_u) / 2, rtol=1e-6)


@pytest.mark.parametrize(
    "change, message",
    [
        (dict(states=np.zeros((5, 2))), r"states: expected H\+1 = 6 rows for 5 controls"),
        (dict(states=np.zeros((6, 3))), r"states: expected shape \(steps, 2\)"),
        (dict(controls=np.zeros((5, 3))), r"controls: expected shape \(steps, 2\)"),
        (dict(features=np.zeros((5, 4))), r"features: expected shape \(steps, 5\)"),
        (dict(features=np.zeros((4, 5))), r"features: expected H = 5 rows"),
        (dict(references=np.zeros((5, 2))), r"references: expected H\+1 = 6 rows"),
        (
            dict(controls=np.zeros((0, 2)), states=np.zeros((1, 2)), features=np.zeros((0, 5))),
            r"at least one step",
        ),
        (dict(theta=np.zeros((5, 3))), r"theta: expected shape \(5, 2\)"),
        (dict(theta=np.full((5, 2), np.nan)), r"theta: expected finite"),
        (dict(t0=-1), r"t0: expected an integer >= 0"),
        (dict(u_prev=np.zeros(3)), r"u_prev: expected shape \(2,\)"),
    ],
)
def test_bad_windows_are_rejected_with_the_field_named(linear_problem, change, message):
    upd = _updater(linear_problem)
    args = dict(
        theta=np.zeros((5, 2)),
        states=np.zeros((6, 2)),
        controls=np.zeros((5, 2)),
        features=np.zeros((5, 5)),
        references=np.zeros((6, 2)),
        t0=0,
        u_prev=None,
    )
    args.update(change)
    theta = args.pop("theta")
    with pytest.raises(ValueError, match=message):
        upd.update(theta, upd.init(np.zeros((5, 2))), **args)


@pytest.mark.parametrize("field", ["states", "controls", "features", "references"])
def test_nan_in_a_logged_array_is_rejected_naming_the_step(linear_problem, field):
    upd = _updater(linear_problem)
    arrays = dict(
        states=np.zeros((6, 2)),
        controls=np.zeros((5, 2)),
        features=np.zeros((5, 5)),
        references=np.zeros((6, 2)),
    )
    arrays[field][3, 1] = np.nan
    with pytest.raises(ValueError, match=rf"{field}: non-finite value at step 103 \(row 3\)"):
        upd.update(np.zeros((5, 2)), upd.init(np.zeros((5, 2))), **arrays, t0=100)


def test_bad_updater_settings_are_rejected():
    with pytest.raises(ValueError, match=r"S: expected a \(n, m\) matrix"):
        TraceUpdater([1.0, 0.0], optax.sgd(1.0))
    with pytest.raises(ValueError, match=r"Q: expected the diagonal as shape \(2,\)"):
        TraceUpdater(np.eye(2), optax.sgd(1.0), Q=[1.0, 1.0, 1.0])
    with pytest.raises(ValueError, match=r"mask: expected entries 0"):
        TraceUpdater(np.eye(2), optax.sgd(1.0), mask=np.full((3, 2), 0.5))
    with pytest.raises(ValueError, match=r"optimizer: expected an optax"):
        TraceUpdater(np.eye(2), 0.1)
    with pytest.raises(ValueError, match=r"Q/R: give them only with the default"):
        TraceUpdater(
            np.eye(2), optax.sgd(1.0), cost=costs.l1(), cost_params={"W": [1, 1]}, Q=[1, 1]
        )


def test_an_overflowing_update_is_refused_and_theta_is_untouched():
    # Finite inputs whose gradient overflows float32: phi * Q e ~ 1e20 * 1e20.
    upd = TraceUpdater(np.eye(2), optax.sgd(1.0), Q=[1.0, 1.0], R=[0.0, 0.0])
    theta = np.ones((2, 2))
    opt_state = upd.init(theta)
    s = np.full((3, 2), 1e20)
    with pytest.raises(FloatingPointError, match="theta and the optimiser state were not"):
        upd.update(theta, opt_state, s, np.zeros((2, 2)), np.full((2, 2), 1e20))
    # The pure function returns theta unchanged and finite=False (what the check above reads).
    trace = upd.window(theta, s, np.zeros((2, 2)), np.full((2, 2), 1e20))
    out = upd._step(
        upd.S,
        cost_params=upd.cost_params,
        mask=jnp.ones((2, 2)),
        theta=jnp.asarray(theta, jnp.float32),
        opt_state=opt_state,
        trace=trace,
    )
    assert not bool(out.finite)
    np.testing.assert_array_equal(out.theta, theta)
