"""PGSD is exactly Algorithm 1, and on Jacobians D S it is the exact gradient of a rescaled cost."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from conftest import algorithm1_gradient, random_trace

import pgsd_jax.envs.linear as linear
from pgsd_jax import estimators
from pgsd_jax.core import costs
from pgsd_jax.core.rollout import rollout
from pgsd_jax.estimators.exact import closed_loop_jacobians, exact_gradient
from pgsd_jax.estimators.pgsd import pgsd_gradient

# Compiled once per shape (eager, each of their many small ops would compile on its own).
pgsd_gradient = jax.jit(pgsd_gradient, static_argnums=1)
closed_loop_jacobians = jax.jit(closed_loop_jacobians)
exact_gradient = jax.jit(exact_gradient, static_argnums=3)
rollout = jax.jit(rollout, static_argnums=6)


@pytest.mark.parametrize("H,n,m,k", [(1, 1, 1, 3), (5, 4, 2, 7), (25, 6, 2, 16)])
def test_pgsd_update_matches_a_hand_computation_of_algorithm_1(H, n, m, k):
    key = jax.random.PRNGKey(H * 100 + n)
    trace = random_trace(key, H, n, m, k)
    ks = jax.random.split(key, 4)
    S = jnp.sign(jax.random.normal(ks[0], (n, m)))
    Q = jnp.abs(jax.random.normal(ks[1], (n,)))
    R = jnp.abs(jax.random.normal(ks[2], (m,)))
    theta = jax.random.normal(ks[3], (k, m))
    alpha = 0.37

    g = pgsd_gradient(S, costs.quadratic(), {"Q": Q, "R": R}, trace)
    updates, _ = optax.sgd(alpha).update(g, optax.sgd(alpha).init(theta), theta)
    theta_new = np.asarray(optax.apply_updates(theta, updates))

    Q64, R64 = np.asarray(Q, np.float64), np.asarray(R, np.float64)
    g_hand = algorithm1_gradient(
        S, lambda t: Q64, lambda t: R64, trace.s, trace.ref, trace.u, trace.phi, trace.t
    )
    expected = np.asarray(theta, np.float64) - alpha * g_hand
    np.testing.assert_allclose(theta_new, expected, rtol=2e-5, atol=2e-5)
    assert not np.allclose(theta_new, np.asarray(theta)), "the update must move theta"


def test_time_varying_Q_reads_row_t_mod_P():
    H, n, m, k = 5, 2, 1, 3
    trace = random_trace(jax.random.PRNGKey(3), H, n, m, k)
    table = jnp.arange(1.0, 1.0 + 7 * n).reshape(7, n)
    S = jnp.ones((n, m))
    g = pgsd_gradient(S, costs.quadratic(), {"Q": table, "R": jnp.zeros(m)}, trace)
    # The same computation with each step's row of the table written in by hand.
    t = np.asarray(trace.t)
    grad_u = np.zeros((H, m))
    for i in range(H):
        for tp in range(i + 1, H + 1):
            q = np.asarray(table)[t[tp] % 7]
            grad_u[i] += np.asarray(S).T @ (q * np.asarray(trace.s[tp] - trace.ref[tp]))
    np.testing.assert_allclose(g, np.asarray(trace.phi).T @ grad_u / H, rtol=1e-5)


def _integrator(D, S, features="time"):
    """s' = s + B u with B = D S exactly: the closed-loop Jacobians are B for all t' > t."""
    B = np.diag(D) @ S
    cfg = linear.Config(
        A=tuple(map(tuple, np.eye(len(D)))),
        B=tuple(map(tuple, B)),
        features=features,
        noise_std=0.1,
    )
    problem = linear.build(cfg)
    return problem.replace(S=jnp.asarray(S, problem.S.dtype))


def test_on_jacobians_D_S_pgsd_is_the_exact_gradient_of_a_rescaled_cost():
    """Theorem 1, first step, with E = 0. With d s_t'/d u_t = D S, the exact gradient of J_Q is
    S^T D Q e summed, which is the PGSD estimate for the cost D Q; and the PGSD estimate for Q is
    the exact gradient for D^-1 Q (the paper writes Q~ = D Q for the second form; with D on the
    left of S, the identity that holds exactly is this one)."""
    D = np.array([0.3, 2.0, 0.7])
    S = np.array([[1.0, 0.0], [0.0, -1.0], [1.0, 0.0]])
    problem = _integrator(D, S)
    theta = jax.random.normal(jax.random.PRNGKey(0), problem.theta0.shape)
    x0 = problem.task.init(problem.params, None)
    trace, _ = rollout(problem, theta, x0, jnp.int32(3), jnp.zeros(2), jax.random.PRNGKey(1), 5)

    ds_du, _ = closed_loop_jacobians(problem, theta, trace)
    for tp in range(5):
        for t in range(5):
            expected = D[:, None] * S if tp >= t else np.zeros_like(S)
            np.testing.assert_allclose(ds_du[tp, :, t, :], expected, atol=1e-6)

    Q, R = problem.cost_params["Q"], problem.cost_params["R"]
    with_q = lambda q: problem.replace(cost_params={"Q": q, "R": R})  # noqa: E731
    pgsd = jax.jit(estimators.make("pgsd").gradient)
    np.testing.assert_allclose(
        exact_gradient(problem, theta, trace),
        pgsd(with_q(jnp.asarray(D, Q.dtype) * Q), theta, trace, None),
        rtol=1e-5,
        atol=1e-7,
    )
    np.testing.assert_allclose(
        pgsd(problem, theta, trace, None),
        exact_gradient(with_q(Q / jnp.asarray(D, Q.dtype)), theta, trace),
        rtol=1e-5,
        atol=1e-7,
    )
    # And it is not the exact gradient of the unscaled cost (D is far from the identity).
    assert not np.allclose(
        pgsd(problem, theta, trace, None), exact_gradient(problem, theta, trace), rtol=0.1
    )
