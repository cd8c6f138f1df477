"""Finite differences of the H-step cost with common random numbers (PEGASUS), with resets.

Each update resets the simulator to the executed window's start (trace.x0 at step trace.t[0],
with trace.u_prev) and replays the window with perturbed parameters and the window's own
recorded noise trace.w: both sides of every difference see identical noise (Ng & Jordan's
PEGASUS), so the difference measures theta alone. J(theta) is the replayed window cost.

* ``directions="auto"`` (default): coordinate-wise when the policy has at most
  ``max_coordinate`` parameters (every task's linear policy), random directions otherwise (a
  network's thousands of parameters).
* ``directions="coordinate"``: central differences along each of the k m parameters,
      g_ij = (J(theta + h E_ij) - J(theta - h E_ij)) / (2 h) / H,      h = sigma,
  2 k m replays per update; with CRN this is the exact gradient of the window up to O(h^2).
* ``directions="random"`` (weight perturbation): K Gaussian directions delta ~ N(0, sigma^2 I)
  (zero on masked parameters),
      g = 1/K sum_k (J(theta + delta_k) - J(theta - delta_k)) / (2 sigma^2) delta_k / H,
  2 K replays; E[g] is the exact g where J is quadratic in theta (E[delta delta^T] = sigma^2 I).
* ``directions="control"``: central differences of the window's cost along each control of
  each step, delta = +/- h e_t added to u_t (the policy responding later), then the exact
  estimator's formula g = 1/H sum_t phi_t grad_u_t^T; 2 H m replays, the cheap one when H*m is
  small (the quadruped's jump: H = 1, m = 1). h = sigma in the control's units.

Where J jumps (contact events, a discrete outcome) these measure its slope over [-h, h] rather
than a derivative, which is why the size is an option.

The 1/H puts g on Algorithm 1's scale, like every estimator here. For a pytree theta the
directions live on its flattened vector (``jax.flatten_util.ravel_pytree``), masked leaf by leaf.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.flatten_util import ravel_pytree

from pgsd_jax.core.policy import tree_size
from pgsd_jax.core.rollout import replay_cost
from pgsd_jax.estimators.base import Estimator
from pgsd_jax.estimators.pgsd import policy_gradient
from pgsd_jax.estimators.reinforce import check_count, check_sigma

Array = jax.Array
DIRECTIONS = ("auto", "coordinate", "random", "control")


def two_sided_costs(problem, theta, trace, deltas) -> tuple[Array, Array]:
    """(J(theta + delta_i), J(theta - delta_i)) for each delta_i, both replaying trace.w from
    trace.x0 (common random numbers). deltas: (N, k, m), or theta's pytree with leaves
    (N, ...) -> two (N,) arrays."""
    J = jax.vmap(lambda d: replay_cost(problem, jax.tree.map(jnp.add, theta, d), trace))
    return J(deltas), J(jax.tree.map(jnp.negative, deltas))


def coordinate_deltas(problem, h: float):
    """h E_ij for every parameter (i, j): (k m, k, m); for a pytree theta0 of P parameters,
    h times each unit vector of its flattened form, as theta's pytree with leaves (P, ...)."""
    if problem.policy is None:
        k, m = problem.theta0.shape
        return h * jnp.eye(k * m, dtype=problem.theta0.dtype).reshape(k * m, k, m)
    flat, unravel = ravel_pytree(problem.theta0)
    return jax.vmap(unravel)(h * jnp.eye(flat.size, dtype=flat.dtype))


def resolve_directions(problem, directions: str, max_coordinate: int) -> str:
    """'coordinate' or 'random' for directions='auto' (by parameter count), else directions."""
    if directions != "auto":
        return directions
    return "coordinate" if tree_size(problem.theta0) <= max_coordinate else "random"


def finite_diff(
    sigma: float = 0.01, K: int = 7, directions: str = "auto", max_coordinate: int = 64
) -> Estimator:
    """Central finite differences with CRN. sigma: perturbation size (> 0): the step h of
    coordinate or control differences, or the standard deviation of random directions; K:
    random directions per update (>= 1, used with directions='random'); directions: 'auto',
    'coordinate', 'random' or 'control'; max_coordinate: with 'auto', the largest parameter
    count still differenced coordinate by coordinate (>= 1)."""
    sigma = check_sigma("finite_diff", sigma)
    K = check_count("finite_diff", "K", K, 1)
    max_coordinate = check_count("finite_diff", "max_coordinate", max_coordinate, 1)
    if directions not in DIRECTIONS:
        raise ValueError(
            f"method.finite_diff.directions: expected one of {DIRECTIONS}, got {directions!r}"
        )

    def gradient(problem, theta, trace, key):
        H = problem.H
        how = resolve_directions(problem, directions, max_coordinate)
        if how == "coordinate":
            deltas = coordinate_deltas(problem, sigma)
            plus, minus = two_sided_costs(problem, theta, trace, deltas)
            if problem.policy is None:
                return ((plus - minus) / (2 * sigma * H)).reshape(theta.shape)
            return ravel_pytree(theta)[1]((plus - minus) / (2 * sigma * H))
        if how == "control":
            m = trace.w.shape[1]
            E = sigma * jnp.eye(H * m, dtype=trace.w.dtype).reshape(H * m, H, m)
            J = jax.vmap(lambda d: replay_cost(problem, theta, trace, d))
            grad_u = ((J(E) - J(-E)) / (2 * sigma)).reshape(H, m)
            return policy_gradient(trace.phi, grad_u, problem.policy, theta)
        if problem.policy is None:
            deltas = sigma * jax.random.normal(key, (K,) + theta.shape, theta.dtype) * problem.mask
            plus, minus = two_sided_costs(problem, theta, trace, deltas)
            return jnp.einsum("n,nkm->km", plus - minus, deltas) / (2 * K * sigma**2 * H)
        leaves, treedef = jax.tree.flatten(theta)
        keys = [key] if len(leaves) == 1 else list(jax.random.split(key, len(leaves)))
        deltas = jax.tree.unflatten(
            treedef,
            [
                sigma * jax.random.normal(kl, (K, *a.shape), a.dtype) * mk
                for kl, a, mk in zip(keys, leaves, jax.tree.leaves(problem.mask), strict=True)
            ],
        )
        plus, minus = two_sided_costs(problem, theta, trace, deltas)
        scale = 2 * K * sigma**2 * H
        return jax.tree.map(lambda d: jnp.tensordot(plus - minus, d, axes=1) / scale, deltas)

    def replays(problem):
        how = resolve_directions(problem, directions, max_coordinate)
        if how == "control":
            return 2.0 * problem.H * problem.task.m
        return 2.0 * tree_size(problem.theta0) if how == "coordinate" else 2.0 * K

    return Estimator("finite_diff", gradient, sigma=0.0, replays=replays)
