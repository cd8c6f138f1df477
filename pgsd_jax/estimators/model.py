"""The gradient of an approximate model: the exact gradient's formula, another model's Jacobians.

The system that executes the window is the task's; only the gradient sees the model. With the
model's one-step Jacobians A^m_j = d f_m/d x, B^m_j = d f_m/d u (the policy's feedback K_j
included in A^m_j, as in :mod:`.exact`), the adjoint recursion of the exact gradient gives

    grad_u_j = g_u[j] + B^m_j^T lambda_{j+1},   lambda_j = O_j^T g_s[j-1] + K_j^T g_u[j]
                                                           + A^m_j^T lambda_{j+1},
    g = 1/H sum_j (d u_j/d theta)^T grad_u_j            (then theta <- theta - alpha g)

where the Jacobians are taken, by ``at``:

* ``"trace"``: at the executed states and controls (x_j, u_j + w_j) of the real window, and the
  cost gradients g_s, g_u at the executed states: the real trajectory, the model's derivatives
  (Westenbroek et al. 2023). One pass: the Jacobians come from the executed pass itself.
* ``"model"``: along the window replayed in the model from the executed start state x_0 with
  the recorded noise, and the cost gradients at the model's states: the exact gradient of the
  model's own prediction of the window's cost.

What the model is (combined in this order):

* ``xml``: another MJCF with the task's joints and actuators (:func:`~pgsd_jax.core.mjx_model.
  with_model`); ``scale``: MuJoCo fields of the MJX model times factors, e.g. ``{"body_mass":
  1.3}`` (:func:`~pgsd_jax.core.mjx_model.scaled`);
* ``kind``: ``"simulator"`` (that MJX model stepped as the task steps), ``"linearized"``
  (the model linearised along the task's reference, :func:`~pgsd_jax.core.linearize.linearize`:
  the time-varying A_t, B_t the LQR controller plans with; for tasks that observe their whole
  state), or the name of a model the task ships (``Task.models``: the car's kinematic
  ``"bicycle"``, :mod:`envs.car.bicycle`). The linearisation of a window's H steps is
  recomputed in each update (the same A_t, B_t every time: a cost, not a difference).

The model starts from the problem's ``model_params`` when set (the nominal model, while each
seed runs its own drawn system: :mod:`pgsd_jax.experiments.procedures.systems`), else from its
``params``.
With no ``xml``, no ``scale`` and ``kind = "simulator"`` the model is then the system, and the
estimate equals :func:`.exact.exact_gradient` to float rounding (tested).
"""

from __future__ import annotations

import functools
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
from jax.flatten_util import ravel_pytree

from pgsd_jax.core import mjx_model
from pgsd_jax.core.costs import window_grads
from pgsd_jax.core.linearize import linearize
from pgsd_jax.core.rollout import model_replay, replay_jacobians, rollout
from pgsd_jax.estimators.base import Estimator
from pgsd_jax.estimators.exact import adjoint_control_gradients
from pgsd_jax.estimators.pgsd import policy_gradient

AT = ("trace", "model")
KINDS = ("simulator", "linearized")
WHAT = "method.model"


@functools.cache
def _load(path: str):
    """(mjx model, data0) of an MJCF, as concrete arrays even when first asked for inside a
    trace (cached across traces, so it must not hold tracers)."""
    with jax.ensure_compile_time_eval():
        return mjx_model.load(path)[1:]


def _check_scale_table(scale) -> dict:
    """scale as a dict {field: factor} (a TOML table, or the pairs a config key freezes it to)."""
    if scale is None:
        return {}
    try:
        table = dict(scale)
    except (TypeError, ValueError):
        raise ValueError(
            f"{WHAT}.scale: expected a table {{field = factor}}, got {scale!r}"
        ) from None
    for name in table:
        if not isinstance(name, str) or not name:
            raise ValueError(f"{WHAT}.scale: expected field names as keys, got {name!r}")
    return table


def _check_state(problem, kind: str) -> None:
    """Static checks (shapes and dtypes only, so they run while tracing, before compiling)."""
    x0 = jax.eval_shape(problem.task.init, problem.params, jax.random.PRNGKey(0))
    leaves = jax.tree.leaves(x0)
    if not all(jnp.issubdtype(a.dtype, jnp.floating) for a in leaves):
        raise ValueError(
            f"{WHAT}: needs a floating-point simulator state (task "
            f"{problem.task.name!r} has integer leaves)"
        )
    nx = sum(int(a.size) for a in leaves)
    if kind == "linearized" and nx != problem.task.n:
        raise ValueError(
            f"{WHAT}.kind: 'linearized' needs a task whose state s is its whole simulator "
            f"state; task {problem.task.name!r} has n = {problem.task.n} but a simulator "
            f"state of {nx} numbers"
        )


def _linear_step(lin, unravel, t0):
    """x_{t+1} = x*_{t+1} + c_t + A_t (x_t - x*_t) + B_t (u_t - u*_t) for t in t0..t0+T-1."""

    def step(x, u, t):
        i = t - t0
        xf = ravel_pytree(x)[0]
        dx = xf - lin.s_ref[i]
        du = u - lin.u_nom[i]
        return unravel(lin.s_ref[i + 1] + lin.c[i] + lin.A[i] @ dx + lin.B[i] @ du)

    return step


def model(at: str = "trace", scale=None, xml: str | None = None, kind: str = "simulator"):
    """The approximate-model gradient as an :class:`Estimator` (module docstring).

    at: 'trace' or 'model'; scale: {MuJoCo field: factor}; xml: path of another MJCF (with the
    task's joints and actuators); kind: 'simulator', 'linearized' or a model the task ships
    (``Task.models``). Options are checked here;
    field names and the xml's structure against the task when the learner is first traced
    (before anything compiles). ValueError naming the option."""
    if at not in AT:
        raise ValueError(f"{WHAT}.at: expected one of {AT}, got {at!r}")
    if not isinstance(kind, str) or not kind:
        raise ValueError(
            f"{WHAT}.kind: expected one of {KINDS} or a model the task ships, got {kind!r}"
        )
    table = _check_scale_table(scale)
    if xml is not None:
        if not isinstance(xml, str | Path) or not Path(xml).is_file():
            raise ValueError(f"{WHAT}.xml: expected the path of an MJCF file, got {xml!r}")
        xml = str(Path(xml).resolve())
        try:  # parsed natively here (no JAX yet: runtime flags may still be unset) ...
            mujoco.MjModel.from_xml_path(xml)
        except ValueError as err:  # MuJoCo's parse errors
            raise ValueError(f"{WHAT}.xml: MuJoCo could not load {xml}: {err}") from None

    def params_of(problem):
        params = problem.params if problem.model_params is None else problem.model_params
        if xml is not None:  # ... and put into MJX when the learner is first traced
            params = mjx_model.with_model(params, *_load(xml), what=f"{WHAT}.xml")
        if table:
            params = mjx_model.scaled(params, table, what=f"{WHAT}.scale")
        return params

    def step_of(problem, t0, T):
        """The model's transition (x, u, t) -> x for the T-step window starting at step t0."""
        _check_state(problem, kind)
        params = params_of(problem)
        if kind == "simulator":
            return lambda x, u, t: problem.task.step(params, x, u)
        if kind != "linearized":
            shipped = dict(problem.task.models)
            if kind not in shipped:
                raise ValueError(
                    f"{WHAT}.kind: expected one of {KINDS} or a model task "
                    f"{problem.task.name!r} ships ({sorted(shipped) or 'it ships none'}), "
                    f"got {kind!r}"
                )
            return lambda x, u, t: shipped[kind](params, x, u, t)
        lin = linearize(problem.replace(params=params), T, t0=t0)
        x0 = problem.task.init(params, jax.random.PRNGKey(0))
        return _linear_step(lin, ravel_pytree(x0)[1], t0)

    def estimate(problem, theta, s, phi, u, trace, jac):
        g_s, g_u = window_grads(
            problem.cost, problem.cost_params, s, trace.ref, u, trace.u_prev, trace.t
        )
        grad_u = adjoint_control_gradients(jac, g_s, g_u)
        return policy_gradient(phi, grad_u, problem.policy, theta)

    def gradient(problem, theta, trace, key):
        step = step_of(problem, trace.t[0], trace.u.shape[0])
        if at == "trace":
            jac = replay_jacobians(problem, theta, trace, model=step)
            return estimate(problem, theta, trace.s, trace.phi, trace.u, trace, jac)
        s, phi, u, jac = model_replay(problem, theta, trace, step)
        return estimate(problem, theta, s, phi, u, trace, jac)

    def window(problem, theta, x0, t0, u_prev, key, steps, sigma):
        if at == "model":
            trace, x_end = rollout(problem, theta, x0, t0, u_prev, key, steps, sigma)
            return trace, x_end, gradient(problem, theta, trace, key)
        step = step_of(problem, t0, steps)
        trace, x_end, jac = rollout(problem, theta, x0, t0, u_prev, key, steps, sigma, True, step)
        return trace, x_end, estimate(problem, theta, trace.s, trace.phi, trace.u, trace, jac)

    return Estimator("model", gradient, replays=0.0, window=window)


model.PATH_OPTIONS = ("xml",)  # options naming files: relative to the config's folder
