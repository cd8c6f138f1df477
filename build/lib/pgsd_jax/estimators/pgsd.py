"""Policy Gradient with the Signed Derivative: Algorithm 1 of Kolter & Ng (RSS 2009).

Every model-dependent term of the policy gradient is a Jacobian d s_t'/d u_t of a future state
with respect to an earlier control. PGSD replaces all of them by one fixed sign matrix S (n, m):

    grad_u_t  = sum_{t'=t+1..H} S^T Q_t' (s_t' - s*_t')  +  R_t u_t          (step 2)
    theta    <- theta - alpha/H * sum_{t=0..H-1} phi(s_t, t) grad_u_t^T       (step 3)

For any differentiable policy u = apply(theta, phi) (theta a pytree; :mod:`pgsd_jax.core.policy`)
step 3's direction is (1/H) sum_t (d u_t/d theta)^T grad_u_t, one ``jax.vjp`` of ``apply`` over
the window's stacked features; for the linear policy it is the phi^T grad_u / H above.

For a general one-step cost, Q_t' (s_t' - s*_t') becomes grad_s C_t' and R_t u_t becomes the
direct gradient of the control cost (see :mod:`pgsd_jax.core.costs`). No model and no simulator
call:
the estimate is a few matrix products on the executed trace.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from pgsd_jax.core import policy as policy_lib
from pgsd_jax.core.costs import window_grads
from pgsd_jax.estimators.base import Estimator

Array = jax.Array


def signed_control_gradients(S: Array, g_s: Array, g_u: Array) -> Array:
    """Step 2. S: (n, m); g_s: (H, n), row j = grad_s C at s_{j+1}; g_u: (H, m) -> (H, m).

    Row t is S^T (g_s[t] + ... + g_s[H-1]) + g_u[t]: the states after u_t, through S.
    """
    tail = jnp.cumsum(g_s[::-1], axis=0)[::-1]
    return tail @ S + g_u


def policy_gradient(phi: Array, grad_u: Array, policy=None, theta=None):
    """Step 3's direction: 1/H sum_t (d u_t/d theta)^T grad_u_t. phi: (H, k), grad_u: (H, m).

    The linear policy (policy None or :func:`~pgsd_jax.core.policy.linear`): phi^T grad_u / H,
    (k, m). Any other policy: one ``jax.vjp`` of ``vmap(apply)`` over the H stacked features at
    theta, applied to grad_u, divided by H: a pytree of theta's structure."""
    H = phi.shape[0]
    if policy_lib.is_linear(policy):
        return phi.T @ grad_u / H
    if theta is None:
        raise ValueError(f"theta: the {policy.name} policy's gradient needs theta, got None")
    _, vjp = jax.vjp(lambda th: jax.vmap(policy.apply, (None, 0))(th, phi), theta)
    (g,) = vjp(grad_u.astype(phi.dtype))
    return jax.tree.map(lambda a: a / H, g)


def pgsd_gradient(S, cost, cost_params, trace, policy=None, theta=None):
    """The PGSD estimate from a trace alone (no model): (k, m) for the linear policy, else a
    pytree of theta's structure (policy and theta are then needed for d u/d theta)."""
    g_s, g_u = window_grads(cost, cost_params, trace.s, trace.ref, trace.u, trace.u_prev, trace.t)
    return policy_gradient(trace.phi, signed_control_gradients(S, g_s, g_u), policy, theta)


def pgsd() -> Estimator:
    """PGSD as an :class:`Estimator`: needs the trace and S (and the policy), nothing else."""

    def gradient(problem, theta, trace, key):
        return pgsd_gradient(
            problem.S, problem.cost, problem.cost_params, trace, problem.policy, theta
        )

    return Estimator("pgsd", gradient)
