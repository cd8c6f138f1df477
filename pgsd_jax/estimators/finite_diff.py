"""Finite differences of the window's cost with common random numbers (PEGASUS-style).

Each perturbed window is replayed from the executed window's start state x0 with its recorded
noise (the same random numbers), so the difference measures the effect of the perturbation
alone. Two spaces, picked by ``space``:

* ``"theta"``:   g_ij = (J(theta + h E_ij) - J(theta - h E_ij)) / (2 h H)      2 k m replays
* ``"control"``: grad_u_t = (J(delta = +h e_t) - J(delta = -h e_t)) / (2 h), then
                 g = 1/H sum_t phi_t grad_u_t^T (the exact estimator's formula)  2 H m replays

Both tend to the exact gradient (1/H) dJ/dtheta as h -> 0 where J is smooth. Where J jumps
(contact events, a discrete outcome) they measure its slope over [-h, h] instead, which is why
h is an option. With H = 1 the control space is the cheap one (2 m replays).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from pgsd_jax.estimators import Estimator
from pgsd_jax.estimators.pgsd import policy_gradient
from pgsd_jax.rollout import replay_cost

SPACES = ("theta", "control")


def finite_diff_gradient(problem, theta, trace, h: float, space: str):
    """Central-difference estimate of (1/H) dJ/dtheta on a trace's window. Returns (k, m)."""
    if space == "theta":
        k, m = theta.shape
        E = jnp.eye(k * m, dtype=theta.dtype).reshape(k * m, k, m)
        J = jax.vmap(lambda e: replay_cost(problem, theta + h * e, trace))
        diff = (J(E) - J(-E)) / (2 * h)
        return diff.reshape(k, m) / problem.H
    H, m = trace.w.shape
    E = jnp.eye(H * m, dtype=trace.w.dtype).reshape(H * m, H, m)
    J = jax.vmap(lambda d: replay_cost(problem, theta, trace, h * d))
    grad_u = ((J(E) - J(-E)) / (2 * h)).reshape(H, m)
    return policy_gradient(trace.phi, grad_u)


def finite_diff(h: float = 1e-3, space: str = "theta") -> Estimator:
    """Central finite differences with common random numbers as an :class:`Estimator`.

    h: the perturbation (in theta's units, or in the control's for space="control").
    ``replays`` is NaN: the count depends on the problem (2 k m or 2 H m windows)."""
    if space not in SPACES:
        raise ValueError(f"method.finite_diff.space: expected one of {SPACES}, got {space!r}")
    if not isinstance(h, int | float) or isinstance(h, bool) or not h > 0:
        raise ValueError(f"method.finite_diff.h: expected a positive number, got {h!r}")

    def gradient(problem, theta, trace, key):
        return finite_diff_gradient(problem, theta, trace, float(h), space)

    return Estimator("finite_diff", gradient, replays=float("nan"))
