"""The exact ("true", model-based) policy gradient through the simulator.

The same formula as PGSD with the real closed-loop Jacobians in place of S:

    grad_u_t = sum_{t'} (d s_t'/d u_t)^T grad_s C_t'  +  sum_tau (d u_tau/d u_t)^T grad_u C_tau,

where d/d u_t perturbs the control at step t and lets the policy respond at later steps
(theta fixed), so the second sum holds the control cost's own closed-loop terms (R_t u_t alone
when tau = t). Then g = 1/H sum_t phi_t grad_u_t^T, which equals (1/H) dJ/dtheta exactly.

The Jacobians come from re-running the recorded window (same start state, same noise) in
forward mode: ``jax.jacfwd`` over an additive perturbation delta (H, m) of the controls, H*m
tangents. Reverse mode does not work through MJX's constraint solver; with few controls forward
mode is also the cheaper direction.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from pgsd_jax.costs import window_grads
from pgsd_jax.estimators import Estimator
from pgsd_jax.estimators.pgsd import policy_gradient
from pgsd_jax.rollout import replay

Array = jax.Array


def closed_loop_jacobians(problem, theta, trace) -> tuple[Array, Array]:
    """(ds_du, du_du): ds_du[t'-1, :, t, :] = d s_t'/d u_t, (H, n, H, m) for t' = 1..H;
    du_du[tau, :, t, :] = d u_tau/d u_t, (H, m, H, m). Forward mode through the simulator."""

    def window(delta):
        s, u = replay(problem, theta, trace, delta)
        return s[1:], u

    return jax.jacfwd(window)(jnp.zeros_like(trace.w))


def exact_control_gradients(ds_du, du_du, g_s, g_u) -> Array:
    """grad_u_t with the real Jacobians. ds_du (H, n, H, m), du_du (H, m, H, m) -> (H, m)."""
    return jnp.einsum("injm,in->jm", ds_du, g_s) + jnp.einsum("iljm,il->jm", du_du, g_u)


def exact_gradient(problem, theta, trace) -> Array:
    """(1/H) dJ/dtheta of the window, through the simulator. Returns (k, m)."""
    ds_du, du_du = closed_loop_jacobians(problem, theta, trace)
    g_s, g_u = window_grads(
        problem.cost, problem.cost_params, trace.s, trace.ref, trace.u, trace.u_prev, trace.t
    )
    return policy_gradient(trace.phi, exact_control_gradients(ds_du, du_du, g_s, g_u))


def exact() -> Estimator:
    """The model-based gradient as an :class:`Estimator`; one forward-mode replay per update."""

    def gradient(problem, theta, trace, key):
        return exact_gradient(problem, theta, trace)

    return Estimator("exact", gradient, replays=1.0)
