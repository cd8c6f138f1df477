"""Time-varying LQR: closed-form checks on the linear system, the learners' noise, bad input."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
import scipy.linalg

import pgsd_jax.envs.linear as linear
from pgsd_jax.estimators import Estimator
from pgsd_jax.experiments import config
from pgsd_jax.learning import controllers, lqr
from pgsd_jax.learning.learn import make_learner


def _problem(**env):
    problem = linear.build(linear.Config(**env))
    return problem.replace(cost_params={"Q": jnp.array([1.0, 2.0]), "R": jnp.array([0.3, 0.1])})


def test_linearization_of_a_linear_plant_is_its_own_matrices():
    with jax.enable_x64(True):
        problem = _problem()
        lin = lqr.linearize(problem, 30)
        A, B = np.asarray(linear.Config().A), np.asarray(linear.Config().B)
        np.testing.assert_allclose(lin.A, np.broadcast_to(A, (30, 2, 2)), atol=1e-14)
        np.testing.assert_allclose(lin.B, np.broadcast_to(B, (30, 2, 2)), atol=1e-14)
        # B is invertible, so the nominal control puts x*_t exactly on x*_{t+1}.
        np.testing.assert_allclose(lin.c, 0.0, atol=1e-12)


def test_long_horizon_gains_equal_the_discrete_riccati_solution():
    with jax.enable_x64(True):
        A = np.array([[1.0, 0.1], [-0.2, 0.97]])
        B = np.array([[0.0, 0.05], [0.1, 0.02]])
        Q, R = np.diag([1.0, 2.0]), np.diag([0.3, 0.1])
        T = 400
        K, k, P0 = lqr.riccati(
            jnp.broadcast_to(A, (T, 2, 2)),
            jnp.broadcast_to(B, (T, 2, 2)),
            jnp.zeros((T, 2)),
            jnp.broadcast_to(Q, (T + 1, 2, 2)),
            jnp.zeros((T + 1, 2)),
            jnp.broadcast_to(R, (T, 2, 2)),
            jnp.zeros((T, 2)),
        )
        P = scipy.linalg.solve_discrete_are(A, B, Q, R)
        K_dare = -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
        np.testing.assert_allclose(K[0], K_dare, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(P0 + Q, P, rtol=1e-9)  # P0 excludes the cost at s_0
        np.testing.assert_array_equal(k, 0.0)


def _optimal_cost(problem, s0, ref, T):
    """min over u of the window's quadratic cost, in closed form (batch least squares)."""
    A, B = np.asarray(problem.params.A), np.asarray(problem.params.B)
    n, m = B.shape
    Phi, Gam = np.zeros((T * n, n)), np.zeros((T * n, T * m))
    M = np.eye(n)
    for t in range(T):  # s_{t+1} = A^{t+1} s0 + sum_{j<=t} A^{t-j} B u_j
        M = A @ M
        Phi[t * n : (t + 1) * n] = M
        for j in range(t + 1):
            Gam[t * n : (t + 1) * n, j * m : (j + 1) * m] = np.linalg.matrix_power(A, t - j) @ B
    Qb = np.kron(np.eye(T), np.diag(np.asarray(problem.cost_params["Q"])))
    Rb = np.kron(np.eye(T), np.diag(np.asarray(problem.cost_params["R"])))
    d = Phi @ s0 - np.asarray(ref[1:]).reshape(-1)
    u = -np.linalg.solve(Gam.T @ Qb @ Gam + Rb, Gam.T @ Qb @ d)
    e = d + Gam @ u
    return 0.5 * e @ Qb @ e + 0.5 * u @ Rb @ u


@pytest.mark.parametrize("R", [(0.3, 0.1), (0.0, 0.0)])
def test_noise_free_linear_plant_tracks_at_the_optimal_cost(R):
    with jax.enable_x64(True):
        problem = _problem(noise_std=0.0)
        problem = problem.replace(cost_params={"Q": jnp.array([1.0, 2.0]), "R": jnp.array(R)})
        T = 40
        ctrl = controllers.make("lqr")
        gains = ctrl.plan(problem, T)
        x0 = problem.task.init(problem.params, None)
        cost, s, _ = jax.jit(lqr.run)(problem, gains, x0, jnp.int32(0), jnp.zeros((T, 2)))
        ref = jax.vmap(problem.task.reference, (None, 0))(problem.params, jnp.arange(T + 1))
        best = _optimal_cost(problem, np.asarray(x0), ref, T)
        np.testing.assert_allclose(float(jnp.sum(cost)), best, rtol=1e-9, atol=1e-18)
        if R == (0.0, 0.0):  # free control: the plant sits on the reference
            np.testing.assert_allclose(s, ref, atol=1e-10)
        assert ctrl.n_params(gains) == T * 2 * (2 + 1)


@pytest.mark.slow
def test_a_controller_sees_exactly_the_learners_noise():
    problem = linear.build(linear.Config())  # tracking features: theta0 is u = -S^T (s - s*)
    n_updates, n = 12, problem.task.n
    zero = Estimator("zero", lambda problem, theta, trace, key: jnp.zeros_like(theta))
    learner = make_learner(zero, optax.sgd(1.0), n_updates)
    keys = jax.random.split(jax.random.PRNGKey(3), 3)
    learned = jax.jit(jax.vmap(learner.run, in_axes=(0, None)))(keys, problem)
    T = n_updates * problem.H
    K = jnp.broadcast_to(problem.theta0[:n].T, (T, problem.task.m, n))
    pd = lqr.Plan(K, jnp.zeros((T, problem.task.m)))
    ctrl = controllers.make("lqr")
    cost, s = jax.jit(jax.vmap(lambda k: controllers.execute(problem, ctrl, pd, k, n_updates)))(
        keys
    )
    np.testing.assert_allclose(cost, learned.cost, rtol=1e-5, atol=1e-8)
    np.testing.assert_allclose(s, learned.s, rtol=1e-5, atol=1e-7)


def test_bad_lqr_input_gives_clear_errors():
    problem = _problem()
    with pytest.raises(ValueError, match=r"method\.lqr\.horizon: the gains must cover"):
        controllers.make("lqr", horizon=10).plan(problem, 50)
    with pytest.raises(ValueError, match=r"method\.lqr\.horizon"):
        controllers.make("lqr", horizon=0)
    with pytest.raises(ValueError, match=r"method\.lqr\.extra_R"):
        controllers.make("lqr", extra_R=-1.0)
    with pytest.raises(ValueError, match=r"method\.lqr: unknown option"):
        controllers.make("lqr", alpha=1.0)
    T = 5
    z = jnp.zeros
    with pytest.raises(ValueError, match=r"lqr\.Q: expected shape \(6, 2, 2\)"):
        lqr.riccati(z((T, 2, 2)), z((T, 2, 2)), z((T, 2)), z((T, 2, 2)), z((T + 1, 2)),
                    z((T, 2, 2)), z((T, 2)))  # fmt: skip
    partial = problem.replace(task=problem.task._replace(observe=lambda params, x, t: 2.0 * x))
    with pytest.raises(ValueError, match=r"method\.lqr: needs observe"):
        controllers.make("lqr").plan(partial, 10)
    raw = config.load_raw(config.default_config_path())
    raw["methods"] = ["pgsd", "lqr"]
    raw["method"]["lqr"] = {"alpha": 1.0}
    with pytest.raises(ValueError, match=r"method\.lqr\.alpha: lqr is a controller"):
        config.from_dict(raw)
    raw["method"].pop("lqr")
    raw["methods"] = ["pgsd", "lqx"]
    with pytest.raises(ValueError, match=r"unknown estimator 'lqx'.*controller of \['lqr'\]"):
        config.from_dict(raw)


def test_lqr_needs_no_config_section():
    raw = config.load_raw(config.default_config_path())
    raw["methods"] = ["pgsd", "lqr"]
    raw.get("method", {}).pop("lqr", None)
    cfg = config.from_dict(raw)
    assert cfg.methods == ("pgsd", "lqr")
