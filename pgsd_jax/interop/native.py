"""PGSD on native MuJoCo C: the task's MJCF stepped by ``mujoco.mj_step``, learning from the
trace alone through the ask/tell loop (:mod:`pgsd_jax.interop.asktell`).

Each step, in plain Python around the C simulator:

    s_t = observe(x_t, t);  u_t = agent.act(s_t, t);  ctrl = u_t + w_t;  mj_step;
    agent.observe(s_{t+1})

with the same noise model as the MJX learner (Gaussian on the controls, ``problem.noise_std``)
and, per seed, the very same noise sequence: :func:`pgsd_jax.interop.asktell.learner_noise`
reproduces
the learner's key schedule, so seed i here sees the w seed i sees under ``jax.vmap``. Nothing
of the simulator reaches the learner: it gets states, controls, features and references.

A task plugs in by name (``run_native_seeds(problem, "arm", ...)``) when its module has
``load_native(env_config)`` (the native ``MjModel`` of its MJCF under that config) and its
simulator state can be read from ``MjData``: by default x = (qpos, qvel), u written to
``data.ctrl`` and one ``mj_step`` per control step; a task that differs defines
``native_bridge(env_config)`` returning a :class:`Bridge` (the car: three actuators for its two
controls, two physics steps per control step).

:func:`native_step` is the other way in: the same native MuJoCo step as a JAX function, a
``jax.pure_callback`` into ``mujoco.rollout``, so that the jitted learner of
:mod:`pgsd_jax.learning.learn` (and any model-free estimator) runs unchanged on native physics
(``env.backend = "native"`` on the arm, the car and the quadruped). Under ``jax.vmap`` the
callback receives every seed at once and steps them in one C call per control step (per jump on
the quadruped), multi-threaded when the call is large enough (:class:`_Pool`).

The state passed in and out is x = (qpos, qvel), or (qpos, qvel, act) for a model with actuator
activations (``na > 0``: filter or integrator dynamics), in MuJoCo's own order
(``mjSTATE_FULLPHYSICS``: time, qpos, qvel, act, ...). Sensors are neither computed nor returned
inside the callbacks (``mjDSBL_SENSOR`` on their copy of the model, ``sensordata=None`` to
``mujoco.rollout``): they change no dynamics, and nothing here reads them. Each callback's pool is
tried once on the model's default state when it is made (:meth:`_Pool.probe`), so a model the
rollout cannot run is a ValueError before anything compiles; a failure inside a callback later
is recorded as a :class:`NativeError` naming the model and what failed, which
:func:`callback_failure` recovers from the ``jax.errors.JaxRuntimeError`` JAX raises in its place.

The step's derivatives by finite differences (:func:`native_jacobians`, :func:`native_tangents`)
live in :mod:`pgsd_jax.interop.native_jacobians`, the callback plumbing (:func:`host_call`,
:class:`_Pool`, the failures) in :mod:`pgsd_jax.interop.native_pool`; both are re-exported here.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from pgsd_jax.core.problem import Problem
from pgsd_jax.interop.asktell import AskTell, learner_noise
from pgsd_jax.interop.native_jacobians import native_jacobians, native_tangents
from pgsd_jax.interop.native_pool import (
    NativeError,
    _checked,
    _Pool,
    callback_failure,
    guarded,
    host_call,
    model_name,
)

__all__ = [
    "QPOS_QVEL",
    "QPOS_QVEL_ACT",
    "Bridge",
    "NativeError",
    "NativeLoop",
    "NativeResult",
    "callback_failure",
    "guarded",
    "host_call",
    "model_name",
    "native_jacobians",
    "native_rollout",
    "native_step",
    "native_tangents",
    "run_native_seeds",
    "state_bridge",
]


class Bridge(NamedTuple):
    """How a task lives in native MuJoCo. get(data) -> x; put(data, x) sets the state;
    ctrl(u) -> the values written to data.ctrl for the (noisy) control u (None: u itself);
    substeps: mj_step calls per control step."""

    get: Callable[[Any], Any]
    put: Callable[[Any, Any], None]
    ctrl: Callable[[np.ndarray], np.ndarray] | None = None
    substeps: int = 1


def _put_qpos_qvel(data, x) -> None:
    data.qpos[:] = np.asarray(x[0])
    data.qvel[:] = np.asarray(x[1])
    if len(x) > 2:
        data.act[:] = np.asarray(x[2])


QPOS_QVEL = Bridge(lambda data: (data.qpos.copy(), data.qvel.copy()), _put_qpos_qvel)
QPOS_QVEL_ACT = Bridge(
    lambda data: (data.qpos.copy(), data.qvel.copy(), data.act.copy()), _put_qpos_qvel
)
"""x = (qpos, qvel, act): a model with actuator activations (``na > 0``)."""


def state_bridge(mj_model) -> Bridge:
    """:data:`QPOS_QVEL`, or :data:`QPOS_QVEL_ACT` for a model with activations."""
    return QPOS_QVEL_ACT if mj_model.na else QPOS_QVEL


def native_rollout(
    mj_model, threads: int | None = None, record: bool = False, name: str | None = None
) -> Callable:
    """run(qpos (nq,), qvel (nv,), ctrl (T, nu)[, act (na,)]) -> (qpos, qvel[, act]) after T
    physics steps of native MuJoCo C with data.ctrl = ctrl[j] at step j; with ``record``, the
    states after every step, (T, nq), (T, nv)[, (T, na)]. ``act`` (the actuator activations) is
    required, and returned, exactly when the model has some (``na > 0``).

    A ``jax.pure_callback`` into ``mujoco.rollout`` on ``threads`` threads (default: the cores
    this process may use), each rollout from a cold solver start (zero warm start, as MJX's step
    from blank data). Under ``jax.vmap`` all seeds go in one call (one C call per control step,
    or per trial). Not differentiable by JAX: :func:`native_jacobians` gives the step's
    Jacobians by finite differences. States come back in qpos's dtype (float32 unless x64 is
    on), as MJX's. ``name`` labels the model in errors (default its ``<mujoco model>`` name);
    the model is stepped once here (:meth:`_Pool.probe`), so one the rollout cannot run is a
    :class:`NativeError` (a ValueError) now, not inside a compiled call.
    """
    mj_model = _checked(mj_model)
    nq, nv, na, nu = mj_model.nq, mj_model.nv, mj_model.na, mj_model.nu
    nx = nq + nv + na
    label = name or model_name(mj_model)
    pool = _Pool(mj_model, threads)
    pool.probe(label)

    def host(packed):  # packed (..., nx + T nu): one argument, one transfer
        batch, flat = packed.shape[:-1], packed.reshape(-1, packed.shape[-1])
        B, T = flat.shape[0], (flat.shape[1] - nx) // nu
        out = pool(flat[:, :nx], flat[:, nx:].reshape(B, T, nu))
        out = out[:, :, 1 : 1 + nx] if record else out[:, -1, 1 : 1 + nx]
        return out.reshape(*batch, *out.shape[1:]).astype(packed.dtype)

    host = guarded(host, label, "mujoco.rollout")

    def run(qpos, qvel, ctrl, act=None):
        if (act is None) != (na == 0):
            raise ValueError(
                f"native MuJoCo: {label} has {na} actuator activations; pass act "
                f"({'(na,)' if na else 'none'})"
            )
        state = [qpos, qvel] + ([act.astype(qpos.dtype)] if na else [])
        packed = jnp.concatenate([*state, ctrl.ravel().astype(qpos.dtype)])
        shape = (ctrl.shape[0], nx) if record else (nx,)
        out = host_call(host, jax.ShapeDtypeStruct(shape, qpos.dtype), packed)
        parts = (out[..., :nq], out[..., nq : nq + nv])
        return (*parts, out[..., nq + nv :]) if na else parts

    return run


def native_step(
    mj_model,
    substeps: int = 1,
    ctrl: Callable | None = None,
    threads=None,
    name: str | None = None,
):
    """step(x, u) -> x' on native MuJoCo C for x = (qpos, qvel), or (qpos, qvel, act) on a
    model with activations, u (m,): ``substeps`` physics steps with data.ctrl = ctrl(u) (a JAX
    function; default u itself). See :func:`native_rollout`."""
    run = native_rollout(mj_model, threads, name=name)

    def step(x, u):
        c = u if ctrl is None else ctrl(u)
        return run(x[0], x[1], jnp.broadcast_to(c, (substeps, c.shape[-1])), *x[2:])

    return step


def _stack(*leaves) -> np.ndarray:
    """One leaf of a pytree stacked over a new leading axis, as NumPy."""
    return np.stack([np.asarray(a) for a in leaves])


class NativeResult(NamedTuple):
    """One seed on native MuJoCo, laid out like :class:`pgsd_jax.learning.learn.Result`.

    cost: (T,) one-step costs (NaN after divergence); theta: (k, m) final (the policy's pytree
    for another policy, NumPy leaves); theta_hist: (U, k, m) after each update (leaves (U, ...));
    diverged: bool; diverged_step: int (-1 if never); seconds: wall time of the loop."""

    cost: np.ndarray
    theta: Any
    theta_hist: Any
    diverged: bool
    diverged_step: int
    seconds: float


class NativeLoop:
    """Learning on native MuJoCo for one problem; the jitted pieces (features, reference,
    observation, the PGSD update) are compiled once and reused by every seed."""

    def __init__(self, problem: Problem, mj_model, optimizer, bridge: Bridge = QPOS_QVEL):
        task, params = problem.task, problem.params
        self.problem, self.mj_model, self.bridge = problem, mj_model, bridge
        self.agent = AskTell.from_problem(problem, optimizer)
        self.observe = jax.jit(lambda x, t: task.observe(params, x, t))

    def run(self, key, n_updates: int) -> NativeResult:
        """Learn for ``n_updates`` windows of H steps on native MuJoCo from seed ``key``.

        Divergence as in the jitted learner: a window with a non-finite state or a one-step
        cost above ``problem.diverge_cost`` stops the seed; theta stays as before that window.
        """
        problem, agent, observe = self.problem, self.agent, self.observe
        H, m = problem.H, problem.task.m
        agent.restart()
        k_init, w = learner_noise(problem, key, n_updates)
        w = np.asarray(w, np.float64).reshape(-1, m)
        data = mujoco.MjData(self.mj_model)
        self.bridge.put(data, problem.task.init(problem.params, k_init))
        mujoco.mj_forward(self.mj_model, data)

        T = n_updates * H
        cost = np.full(T, np.nan)
        hist = [None] * n_updates  # theta after each update (any pytree)
        diverged_step = -1
        start = time.perf_counter()
        s = np.asarray(observe(self.bridge.get(data), 0))
        ctrl = self.bridge.ctrl or (lambda u: u)
        for t in range(T):
            u = agent.act(s, t)
            data.ctrl[:] = ctrl(u + w[t])
            for _ in range(self.bridge.substeps):
                mujoco.mj_step(self.mj_model, data)
            s = np.asarray(observe(self.bridge.get(data), t + 1))
            if not np.all(np.isfinite(s)):
                diverged_step = t - t % H
                break
            before = agent.theta
            out = agent.observe(s)
            if out is None:
                continue
            costs = np.asarray(out.costs, np.float64)
            if not np.all(np.isfinite(costs)) or np.any(costs > float(problem.diverge_cost)):
                agent.theta, diverged_step = before, t + 1 - H
                break
            cost[t + 1 - H : t + 1] = costs
            hist[t // H] = agent.theta
        if diverged_step >= 0:
            hist[diverged_step // H :] = [agent.theta] * (n_updates - diverged_step // H)
        return NativeResult(
            cost=cost,
            theta=jax.tree.map(np.asarray, agent.theta),
            theta_hist=jax.tree.map(_stack, *hist),
            diverged=diverged_step >= 0,
            diverged_step=diverged_step,
            seconds=time.perf_counter() - start,
        )


def run_native_seeds(problem: Problem, native: tuple, keys, n_updates: int, optimizer) -> dict:
    """:meth:`NativeLoop.run` for each key in turn (a loop, as on real systems). ``native``:
    (mj_model, bridge) of the task (:func:`pgsd_jax.experiments.tasks.native_model` looks them
    up by task name). Returns a dict of arrays (theta and theta_hist: pytrees of arrays for a
    policy other than the linear one) with a leading seeds axis: cost (seeds, T), theta,
    theta_hist, diverged, diverged_step, and seconds (seeds,)."""
    mj_model, bridge = native
    loop = NativeLoop(problem, mj_model, optimizer, bridge)
    runs = [loop.run(k, n_updates) for k in keys]
    return {f: jax.tree.map(_stack, *[getattr(r, f) for r in runs]) for f in NativeResult._fields}
