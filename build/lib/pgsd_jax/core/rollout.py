"""Running a policy: H steps from a state as one ``lax.scan``, recorded as a :class:`Trace`.

At every step t (starting at t0):
    s_t = observe(x_t, t),  phi_t = phi(s_t, t),  u_t = apply(theta + eps_t, phi_t) + delta_t,
    x_{t+1} = step(x_t, u_t + w_t),
with the problem's policy (``apply(theta, phi) = theta^T phi`` for the linear one; theta any
pytree), control noise w_t ~ N(0, diag(noise_std^2)) and parameter noise eps_t ~ N(0, sigma^2)
on every leaf of theta
(only REINFORCE-style estimators execute a noisy policy; sigma = 0 otherwise). ``delta`` is an
additive control perturbation, zero when executing. With ``jacobians=True`` the same pass also
returns each step's Jacobians in forward mode (:class:`StepJacobians`; or the task's own,
``Task.jacobians``, for a step JAX cannot differentiate), from which the exact
estimator builds the closed-loop derivatives d s_t'/d u_t; with ``model`` they are another
transition's Jacobians at the executed states (the approximate-model estimator's), and
:func:`model_replay` re-runs a window in such a model.

The trace keeps the start state x0 and the noise it saw, so any window can be replayed exactly
(common random numbers). A trace is everything PGSD needs: a logged trace from a real system
has the same fields (x0 can then be None).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jax.flatten_util import ravel_pytree

from pgsd_jax.core.costs import step_costs, window_cost
from pgsd_jax.core.problem import Problem, policy_of

Array = jax.Array


class Trace(NamedTuple):
    """One window of H executed steps (H+1 states).

    s: (H+1, n) states s_0..s_H        ref: (H+1, n) references s*_0..s*_H
    phi: (H, k) features phi(s_t, t)    u: (H, m) controls u_0..u_{H-1} (before noise)
    w: (H, m) control noise             eps: (H, k, m) parameter noise (zeros if sigma = 0);
                                        for a pytree theta, theta's structure, leaves (H, ...)
    t: (H+1,) int step indices          u_prev: (m,) the control applied just before s_0
    x0: simulator state at s_0 (pytree), for replays
    """

    s: Array
    ref: Array
    phi: Array
    u: Array
    w: Array
    eps: Array
    t: Array
    u_prev: Array
    x0: Any


def sample_noise(problem: Problem, key: Array, steps: int, sigma: float = 0.0):
    """(w, eps): control noise (steps, m) and parameter noise for one window: (steps, k, m)
    for the linear policy, else theta's structure with leaves (steps, ...) (one key per leaf,
    split from the parameter-noise key when there are several).

    eps is zero on parameters the mask forces to zero (noise there would break the structure).
    """
    k_w, k_eps = jax.random.split(key)
    task = problem.task
    w = problem.noise_std * jax.random.normal(k_w, (steps, task.m))
    if problem.policy is None:
        if sigma > 0:
            eps = sigma * jax.random.normal(k_eps, (steps, task.k, task.m)) * problem.mask
        else:
            eps = jnp.zeros((steps, task.k, task.m))
        return w, eps
    leaves, treedef = jax.tree.flatten(problem.theta0)
    if sigma > 0:
        keys = [k_eps] if len(leaves) == 1 else list(jax.random.split(k_eps, len(leaves)))
        masks = jax.tree.leaves(problem.mask)
        eps = [
            sigma * jax.random.normal(kl, (steps, *jnp.shape(a))) * mk
            for kl, a, mk in zip(keys, leaves, masks, strict=True)
        ]
    else:
        eps = [jnp.zeros((steps, *jnp.shape(a))) for a in leaves]
    return w, jax.tree.unflatten(treedef, eps)


class StepJacobians(NamedTuple):
    """Per-step Jacobians along a window; n_x is the size of the flattened simulator state.

    A: (H, n_x, n_x) closed loop d x_{j+1}/d x_j (the policy's feedback included)
    B: (H, n_x, m)   d x_{j+1}/d u_j
    O: (H+1, n, n_x) d s_j/d x_j
    K: (H, m, n_x)   d u_j/d x_j (the policy through its features)
    """

    A: Array
    B: Array
    O: Array
    K: Array


def _value_and_jacobians(f, xf, u):
    """f(xf, u) and its Jacobians (d/dxf, d/du), by forward mode with n_x + m tangents."""
    nx, m = xf.shape[0], u.shape[0]
    eye = jnp.eye(nx + m, dtype=xf.dtype)
    out, tangents = jax.vmap(lambda t: jax.jvp(f, (xf, u), (t[:nx], t[nx:])), out_axes=(None, 0))(
        eye
    )
    return out, tangents[:nx].T, tangents[nx:].T


def _run(
    problem: Problem, theta, x0, t0, w, eps, delta, jacobians: bool = False, step=None, model=None
):
    """Scan the closed loop over len(w) steps.

    step(x, u, t) -> x: the transition that executes (default the task's, ``task.step(params,
    x, u)``, differentiated by ``task.jacobians`` when the task has them); model(x, u, t) -> x:
    the one whose Jacobians are taken (default ``step``), so a window can run on one system and
    be differentiated in another.
    Returns (x_end, s (H+1, n), phi (H, k), u (H, m), StepJacobians or None).
    """
    task, params = problem.task, problem.params
    apply = policy_of(problem).apply
    x0_flat, unravel = ravel_pytree(x0)
    own_jacobians = None
    if step is None:
        step = lambda x, u, t: task.step(params, x, u)  # noqa: E731
        own_jacobians = task.jacobians
    if model is None:
        model = step

    def body(x_t, inputs):
        t, w_t, eps_t, delta_t = inputs
        s_t = task.observe(params, x_t, t)
        phi_t = task.features(params, s_t, t)
        theta_t = jax.tree.map(jnp.add, theta, eps_t)  # theta + eps_t
        u_t = apply(theta_t, phi_t) + delta_t
        if not jacobians:
            return step(x_t, u_t + w_t, t), (s_t, phi_t, u_t, None)
        xf = ravel_pytree(x_t)[0]
        f = lambda xf, u: ravel_pytree(model(unravel(xf), u + w_t, t))[0]  # noqa: E731
        if model is step and own_jacobians is not None:  # e.g. native MuJoCo C's differences
            x_next, Fx, Fu = own_jacobians(params, x_t, u_t + w_t)
        elif model is step:
            x_next, Fx, Fu = _value_and_jacobians(f, xf, u_t)
        else:  # executed by one transition, differentiated in another
            _, Fx, Fu = _value_and_jacobians(f, xf, u_t)
            x_next = ravel_pytree(step(x_t, u_t + w_t, t))[0]
        obs = lambda xf: task.observe(params, unravel(xf), t)  # noqa: E731
        pol = lambda xf: apply(theta_t, task.features(params, obs(xf), t))  # noqa: E731
        K = jax.jacfwd(pol)(xf)
        jac = (Fx + Fu @ K, Fu, jax.jacfwd(obs)(xf), K)
        return unravel(x_next), (s_t, phi_t, u_t, jac)

    steps = w.shape[0]
    t = t0 + jnp.arange(steps)
    x_end, (s, phi, u, jac) = jax.lax.scan(body, x0, (t, w, eps, delta))
    s_end = task.observe(params, x_end, t0 + steps)
    if jacobians:
        obs_end = lambda xf: task.observe(params, unravel(xf), t0 + steps)  # noqa: E731
        O_end = jax.jacfwd(obs_end)(ravel_pytree(x_end)[0])
        A, B, O, K = jac
        jac = StepJacobians(A, B, jnp.concatenate([O, O_end[None]]), K)
    return x_end, jnp.concatenate([s, s_end[None]]), phi, u, jac


def rollout(
    problem: Problem,
    theta,
    x0,
    t0,
    u_prev,
    key,
    steps: int,
    sigma: float = 0.0,
    jacobians: bool = False,
    model=None,
):
    """Execute ``steps`` steps from x0 at step t0. Returns (trace, x_end), or
    (trace, x_end, StepJacobians) with ``jacobians=True`` (forward mode during the same pass;
    of ``model(x, u, t) -> x`` at the executed states and controls if given, else of the task).

    theta: (k, m), or the policy's pytree; t0: () int; u_prev: (m,); key: PRNG key for this
    window's noise.
    """
    w, eps = sample_noise(problem, key, steps, sigma)
    zero = jnp.zeros_like(w)
    x_end, s, phi, u, jac = _run(problem, theta, x0, t0, w, eps, zero, jacobians, model=model)
    t = t0 + jnp.arange(steps + 1)
    ref = jax.vmap(problem.task.reference, (None, 0))(problem.params, t)
    trace = Trace(s, ref, phi, u, w, eps, t, u_prev, x0)
    return (trace, x_end, jac) if jacobians else (trace, x_end)


def replay(problem: Problem, theta, trace: Trace, delta=None) -> tuple[Array, Array]:
    """Re-execute a trace's window from trace.x0 with its recorded noise.

    delta: (H, m) additive control perturbations (default zero). Returns (s (H+1, n), u (H, m)).
    """
    if delta is None:
        delta = jnp.zeros_like(trace.w)
    _, s, _, u, _ = _run(problem, theta, trace.x0, trace.t[0], trace.w, trace.eps, delta)
    return s, u


def replay_jacobians(problem: Problem, theta, trace: Trace, model=None) -> StepJacobians:
    """The per-step Jacobians of a trace's window, re-executed from trace.x0 in forward mode:
    of the task, or of ``model(x, u, t) -> x`` at the re-executed states and controls."""
    zero = jnp.zeros_like(trace.w)
    args = (problem, theta, trace.x0, trace.t[0], trace.w, trace.eps, zero, True)
    return _run(*args, model=model)[-1]


def model_replay(problem: Problem, theta, trace: Trace, model):
    """The trace's window replayed in ``model(x, u, t) -> x`` from trace.x0 with its recorded
    noise, with the model's per-step Jacobians along that replay. Returns (s (H+1, n),
    phi (H, k), u (H, m), StepJacobians)."""
    zero = jnp.zeros_like(trace.w)
    args = (problem, theta, trace.x0, trace.t[0], trace.w, trace.eps, zero, True)
    _, s, phi, u, jac = _run(*args, step=model)
    return s, phi, u, jac


def trace_costs(problem: Problem, trace: Trace) -> Array:
    """Per-step cost c_state(s_{t+1}) + c_control(u_t) of a trace, (H,)."""
    return step_costs(
        problem.cost, problem.cost_params, trace.s, trace.ref, trace.u, trace.u_prev, trace.t
    )


def replay_cost(problem: Problem, theta, trace: Trace, delta=None) -> Array:
    """J of the trace's window re-executed with theta (and perturbations delta), ()."""
    s, u = replay(problem, theta, trace, delta)
    return window_cost(problem.cost, problem.cost_params, s, trace.ref, u, trace.u_prev, trace.t)
