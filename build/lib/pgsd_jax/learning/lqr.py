"""Time-varying LQR along the task's reference: the model-based controller of the paper's Fig. 5.

The task must observe its whole simulator state (s = flattened x), so the reference s*_t is a
simulator state x*_t. Along it, for t = 0..T-1:

    u*_t = argmin_u |f(x*_t, u) - x*_{t+1}|^2          nominal control (Gauss-Newton steps)
    A_t = df/dx, B_t = df/du at (x*_t, u*_t)           by jax.jacfwd
    c_t = f(x*_t, u*_t) - x*_{t+1}                     what the nominal control misses

so the deviation e_t = s_t - s*_t evolves as e_{t+1} ~ A_t e_t + B_t v_t + c_t, v_t = u_t - u*_t.
The cost is the learners' own one-step cost on the same deviations, expanded to second order at
the reference (exact for the quadratic cost): Q_t, q_t from c_state(t, e) at e = 0 and R_t, r_t
from c_control(t, u, u*_{t-1}) at u*_t, plus an optional extra diagonal control weight.
Minimising sum_t c_state(t+1, e_{t+1}) + c_control(t, u_t) backwards (``lax.scan``), with the
value after step t written 1/2 e^T P e + p^T e (P_T = p_T = 0):

    P' = P + Q_{t+1},  p' = p + q_{t+1}
    Q_vv = R_t + B^T P' B,  Q_ve = B^T P' A,  Q_v = r_t + B^T (p' + P' c)
    K_t = -Q_vv^{-1} Q_ve,  k_t = -Q_vv^{-1} Q_v
    P <- A^T P' A + Q_ve^T K_t,  p <- A^T (p' + P' c) + Q_ve^T k_t

The controller applies u_t = u*_t + k_t + K_t (s_t - s*_t) to the noisy system: time-varying
gains with feedforward, m (n + 1) parameters per step, T m (n + 1) in all.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from pgsd_jax.core.costs import step_costs
from pgsd_jax.core.linearize import Linearization, check_full_state, linearize
from pgsd_jax.core.problem import Problem

Array = jax.Array
__all__ = [
    "Linearization",
    "Plan",
    "check_full_state",
    "linearize",
    "plan",
    "quadraticize",
    "riccati",
    "run",
]


class Plan(NamedTuple):
    """Gains of a time-varying LQR for steps 0..T-1: K (T, m, n) feedback on s_t - s*_t and
    u_ff (T, m) = u*_t + k_t, the control at zero deviation."""

    K: Array
    u_ff: Array


def quadraticize(problem: Problem, lin: Linearization, extra_R=0.0):
    """Second-order expansion of the problem's one-step cost along the reference.

    Returns (Q (T+1, n, n), q (T+1, n)) of c_state(t, e) at e = 0 and (R (T, m, m), r (T, m))
    of c_control(t, u, u*_{t-1}) at u = u*_t, with diag(extra_R) added to R."""
    cost, cp = problem.cost, problem.cost_params
    e0 = jnp.zeros(problem.task.n, lin.s_ref.dtype)
    Q = jax.vmap(lambda t: jax.hessian(cost.state, argnums=2)(cp, t, e0))(lin.t)
    q = jax.vmap(lambda t: jax.grad(cost.state, argnums=2)(cp, t, e0))(lin.t)
    u_before = jnp.concatenate([jnp.zeros_like(lin.u_nom[:1]), lin.u_nom[:-1]])
    ctrl = lambda t, u, up: cost.control(cp, t, u, up)  # noqa: E731
    R = jax.vmap(jax.hessian(ctrl, argnums=1))(lin.t[:-1], lin.u_nom, u_before)
    r = jax.vmap(jax.grad(ctrl, argnums=1))(lin.t[:-1], lin.u_nom, u_before)
    R = R + jnp.diag(jnp.broadcast_to(jnp.asarray(extra_R, R.dtype), (problem.task.m,)))
    return Q, q, R, r


def riccati(A, B, c, Q, q, R, r) -> tuple[Array, Array, Array]:
    """Finite-horizon affine LQR, backwards in a ``lax.scan`` (the module docstring's recursion).

    A (T, n, n), B (T, n, m), c (T, n): e_{t+1} = A_t e_t + B_t v_t + c_t;
    Q (T+1, n, n), q (T+1, n): state cost 1/2 e^T Q_t e + q_t^T e (row 0 is unused);
    R (T, m, m), r (T, m): control cost 1/2 v^T R_t v + r_t^T v.
    Returns (K (T, m, n), k (T, m), P_0 (n, n)): v_t = K_t e_t + k_t is optimal.
    Raises ValueError when the shapes do not share one horizon T.
    """
    T, n, m = B.shape
    expected = {
        "A": (A, (T, n, n)),
        "c": (c, (T, n)),
        "Q": (Q, (T + 1, n, n)),
        "q": (q, (T + 1, n)),
        "R": (R, (T, m, m)),
        "r": (r, (T, m)),
    }
    for name, (arr, shape) in expected.items():
        if tuple(jnp.shape(arr)) != shape:
            raise ValueError(
                f"lqr.{name}: expected shape {shape} for horizon T = {T} (from B {B.shape}), "
                f"got {tuple(jnp.shape(arr))}"
            )

    def back(carry, inputs):
        P, p = carry
        A_t, B_t, c_t, Q_next, q_next, R_t, r_t = inputs
        P, p = P + Q_next, p + q_next
        Pc = p + P @ c_t
        Q_vv = R_t + B_t.T @ P @ B_t
        Q_ve = B_t.T @ P @ A_t
        Q_v = r_t + B_t.T @ Pc
        K_t = -jnp.linalg.solve(Q_vv, Q_ve)
        k_t = -jnp.linalg.solve(Q_vv, Q_v)
        P_new = A_t.T @ P @ A_t + Q_ve.T @ K_t
        p_new = A_t.T @ Pc + Q_ve.T @ k_t
        return (0.5 * (P_new + P_new.T), p_new), (K_t, k_t)

    zero = (jnp.zeros((n, n), B.dtype), jnp.zeros(n, B.dtype))
    (P0, _), (K, k) = jax.lax.scan(back, zero, (A, B, c, Q[1:], q[1:], R, r), reverse=True)
    return K, k, P0


def plan(problem: Problem, T: int, extra_R=0.0) -> Plan:
    """The LQR :class:`Plan` tracking the reference for steps 0..T-1 (T >= 1)."""
    lin = linearize(problem, T)
    Q, q, R, r = quadraticize(problem, lin, extra_R)
    K, k, _ = riccati(lin.A, lin.B, lin.c, Q, q, R, r)
    return Plan(K, lin.u_nom + k)


def run(problem: Problem, gains: Plan, x0, t0, w) -> tuple[Array, Array, Array]:
    """Apply u_t = u_ff_t + K_t (s_t - s*_t) for len(w) steps from x0 at step t0 (t0 + len(w)
    must not exceed the plan's horizon; later steps reuse its last gains).

    w: (T, m) control noise. Returns (one-step costs (T,), s (T+1, n), u (T, m))."""
    task, params = problem.task, problem.params

    def body(x, inputs):
        t, w_t = inputs
        s_t = task.observe(params, x, t)
        i = jnp.minimum(t, gains.K.shape[0] - 1)
        u_t = gains.u_ff[i] + gains.K[i] @ (s_t - task.reference(params, t))
        return task.step(params, x, u_t + w_t), (s_t, u_t)

    steps = w.shape[0]
    t = t0 + jnp.arange(steps)
    x_end, (s, u) = jax.lax.scan(body, x0, (t, w))
    s = jnp.concatenate([s, task.observe(params, x_end, t0 + steps)[None]])
    t_all = t0 + jnp.arange(steps + 1)
    ref = jax.vmap(task.reference, (None, 0))(params, t_all)
    c = step_costs(problem.cost, problem.cost_params, s, ref, u, jnp.zeros(task.m), t_all)
    return c, s, u


def n_params(gains: Plan) -> int:
    """Number of numbers in the plan: T m (n + 1)."""
    return int(gains.K.size + gains.u_ff.size)
