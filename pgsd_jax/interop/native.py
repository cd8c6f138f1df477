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
"""

from __future__ import annotations

import copy
import threading
import time
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from jax.experimental.buffer_callback import buffer_callback
from mujoco import rollout

from pgsd_jax._checks import cores
from pgsd_jax.core.problem import Problem
from pgsd_jax.interop.asktell import AskTell, learner_noise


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


class NativeError(ValueError):
    """Native MuJoCo failed on a model: the message names the model and what failed."""


_FAILURES: list[NativeError] = []  # the latest failures inside callbacks, newest last
_FAILURES_LOCK = threading.Lock()


def model_name(mj_model) -> str:
    """The model's ``<mujoco model="...">`` name, or ``'the model'`` where it has none."""
    name = bytes(mj_model.names).split(b"\0", 1)[0].decode(errors="replace")
    return repr(name) if name else "the model"


def callback_failure(error: BaseException) -> NativeError | None:
    """The :class:`NativeError` a native callback raised inside the jitted call that failed
    with ``error`` (JAX re-raises any exception of a host callback as a
    ``jax.errors.JaxRuntimeError`` holding its text), or None if ``error`` is not one."""
    text = str(error)
    with _FAILURES_LOCK:
        for failure in reversed(_FAILURES):
            if str(failure) in text:
                return failure
    return None


def _guarded(host: Callable, label: str, what: str) -> Callable:
    """``host`` with any exception it raises turned into a recorded :class:`NativeError`."""

    def call(packed):
        try:
            return host(packed)
        except Exception as err:  # any failure in C or NumPy, named
            failure = NativeError(
                f"native MuJoCo: {what} on {label} failed inside the jitted learner "
                f"(a host callback): {type(err).__name__}: {err}"
            )
            with _FAILURES_LOCK:
                _FAILURES[:] = [*_FAILURES[-7:], failure]
            raise failure from err

    return call


def host_call(host: Callable, out: jax.ShapeDtypeStruct, packed: jax.Array) -> jax.Array:
    """``host(packed as NumPy) -> NumPy`` of ``out``'s shape, called from jitted code; under
    ``jax.vmap`` once for all seeds (the batch axes lead, ``vmap_method="broadcast_all"``).

    On the CPU a ``buffer_callback`` (jax.experimental): XLA's own buffers reach ``host`` as
    NumPy views and the result is written into the output buffer in place, where
    ``jax.pure_callback`` wraps each argument in a ``jax.Array`` and copies the result back.
    Measured here (jax 0.10.2, a 10 x 30 float32 identity in a 2000-step ``fori_loop``): 8 us
    per call against 79 us. Its price: XLA does not know how to split it over devices, so under
    a seed-sharded ``jax.jit`` every device would run the whole batch; the learners shard the
    seeds with ``jax.shard_map`` (:func:`pgsd_jax.learning.seeds.over_seeds`), where
    each device calls it on its own seeds. Elsewhere than the CPU, ``jax.pure_callback``."""
    if jax.default_backend() != "cpu":  # jax.Arrays arrive there: no JAX inside the callback
        wrapped = lambda packed: host(np.asarray(packed))  # noqa: E731
        return jax.pure_callback(wrapped, out, packed, vmap_method="broadcast_all")

    def fill(ctx, result, packed):
        np.asarray(result)[...] = host(np.asarray(packed))

    return buffer_callback(fill, out, vmap_method="broadcast_all")(packed)


def _checked(mj_model):
    """A copy of mj_model for callbacks: no auto-reset, no sensors; (qpos, qvel[, act]) is the
    state passed in and out."""
    # An unstable step gives NaN states as in MJX (so the learner flags the seed diverged)
    # instead of MuJoCo's silent reset to qpos0, which would look like a finite, bad state.
    # Sensors change no dynamics and nothing reads them here: not computing them saves their
    # cost (and mujoco.rollout then needs no sensordata buffer).
    mj_model = copy.copy(mj_model)
    mj_model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_AUTORESET)
    mj_model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_SENSOR)
    return mj_model


class _Pool:
    """Batched open-loop rollouts of one model on the host: ``pool(qpos_qvel (B, nq + nv),
    ctrl (B, T, nu))`` -> full physics states after every step, (B, T, nstate) float64 (time,
    qpos, qvel, ...). Each rollout starts from a cold solver (zero warm start, as MJX's step
    from blank data).

    One ``mujoco.rollout`` thread pool and its MjData, made on the first call and used under a
    lock: callbacks may come from several XLA threads (one per device when the seeds are
    sharded), and thread-local storage would die with each callback's Python thread state
    (taking the pool with it).

    A call of fewer than ``MIN_STEPS_PER_THREAD`` physics steps per thread runs on the calling
    thread alone: handing a few short rollouts to the pool costs more than it saves. Measured on
    the car (2 cores): the PGSD learner's per-step call (10 seeds x 2 steps) 616 us per control
    step on 1 thread against 743 us on 2; its exact learner's (10 seeds x 29 perturbations x 2
    steps) 1.3x faster on 2 threads; the same at 100 seeds x 2 steps either way. Such calls take
    a serial runner and MjData of their own from a free list, so that two devices' callbacks
    step at once (``mujoco.rollout`` releases the GIL: two 5-seed car rollouts in two threads
    took 116 ms against 100 ms for one)."""

    MIN_STEPS_PER_THREAD = 64

    def __init__(self, mj_model, threads: int | None = None):
        self.model = mj_model
        spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        self.template = np.zeros(mujoco.mj_stateSize(mj_model, spec))
        mujoco.mj_getState(mj_model, mujoco.MjData(mj_model), self.template, spec)
        self.threads = threads or cores()
        self.lock, self.pool, self.free = threading.Lock(), {}, []

    def probe(self, label: str) -> None:
        """One step of the model's default state with zero controls, through the same
        ``mujoco.rollout`` call as every batch (not counted as one: :meth:`__call__` is not
        used); NativeError naming ``label`` and MuJoCo's message if it cannot run the model."""
        m = self.model
        out = np.empty((1, 1, len(self.template)))
        try:
            runner = rollout.Rollout(nthread=0)
            self._run(runner, [mujoco.MjData(m)], self.template[None].copy(),
                      np.zeros((1, 1, m.nu)), out)  # fmt: skip
        except Exception as err:  # MuJoCo's own message, the model named
            raise NativeError(
                f"native MuJoCo: mujoco.rollout cannot step {label}: {type(err).__name__}: {err}"
            ) from None

    def __call__(self, x: np.ndarray, control: np.ndarray) -> np.ndarray:
        nx = self.model.nq + self.model.nv + self.model.na
        B, T = control.shape[:2]
        state = np.tile(self.template, (B, 1))
        state[:, 1 : 1 + nx] = x
        control = np.ascontiguousarray(control, np.float64)
        out = np.empty((B, T, len(self.template)))
        if B * T >= self.MIN_STEPS_PER_THREAD * self.threads:
            with self.lock:
                if not self.pool:
                    n = self.threads
                    self.pool["rollout"] = rollout.Rollout(nthread=n if n > 1 else 0)
                    self.pool["datas"] = [mujoco.MjData(self.model) for _ in range(n)]
                self._run(self.pool["rollout"], self.pool["datas"], state, control, out)
            return out
        with self.lock:
            slot = self.free.pop() if self.free else None
        if slot is None:
            slot = (rollout.Rollout(nthread=0), [mujoco.MjData(self.model)])
        try:
            self._run(*slot, state, control, out)
        finally:
            with self.lock:
                self.free.append(slot)
        return out

    def _run(self, runner, datas, state, control, out) -> None:
        B, T = control.shape[:2]
        runner.rollout(
            [self.model] * B, datas, state, control,
            control_spec=mujoco.mjtState.mjSTATE_CTRL.value, skip_checks=True, nstep=T,
            initial_warmstart=np.zeros((B, self.model.nv)), state=out, sensordata=None,
        )  # fmt: skip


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

    host = _guarded(host, label, "mujoco.rollout")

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


def native_jacobians(
    mj_model,
    substeps: int = 1,
    ctrl: Callable | None = None,
    eps: float = 1e-7,
    centered: bool = False,
    threads=None,
    name: str | None = None,
) -> Callable:
    """jac(x, u) -> (x' (n_x,), F_x (n_x, n_x), F_u (n_x, m)): the step of :func:`native_step`
    and its Jacobians on the flattened state x = (qpos, qvel[, act]) (n_x = nq + nv + na), by
    finite differences of native MuJoCo C.

    Each of the n_x state entries and nu actuator controls is moved by ``eps`` (both ways with
    ``centered``) and the control step rerun from the same state: 1 + n_x + nu rollouts of
    ``substeps`` physics steps (1 + 2 (n_x + nu) centred), all in one multi-threaded C call, in
    float64 on the host whatever JAX's dtype; under ``jax.vmap`` every seed's too. d x'/d u is
    d x'/d ctrl times the JAX Jacobian of ``ctrl`` (the map from controls to actuators).
    A quaternion entry is moved off the unit sphere like any other; MuJoCo normalises
    quaternions in its kinematics and integration, as MJX does, so the columns agree with MJX's
    forward mode. Across a contact event inside the step a difference is not a derivative, so
    ``eps`` is small: on 150 control steps of the car (tests/test_car.py) the closed-loop
    d x'/d x agrees with MJX's forward mode to a median 7e-5 and at most 1.1e-3 (relative,
    per step) at eps = 1e-7 or 1e-8, forward or centred; at 1e-6 forward, two steps by 3e-2,
    at 1e-5 centred, one by 1e2 (a contact switching inside the difference).

    MuJoCo ships ``mjd_transitionFD`` for one physics step in tangent space; this differences
    the whole control step (substeps and the actuator map) in the learner's coordinates, batched
    over seeds, which that function does not.
    """
    mj_model = _checked(mj_model)
    nx = mj_model.nq + mj_model.nv + mj_model.na
    nu = mj_model.nu
    ni = nx + nu
    label = name or model_name(mj_model)
    pool = _Pool(mj_model, threads)
    pool.probe(label)
    signs = (1.0, -1.0) if centered else (1.0,)
    moves = np.concatenate([np.zeros((1, ni))] + [s * eps * np.eye(ni) for s in signs])

    def host(packed):  # packed (..., n_x + nu): the state and the actuator controls
        batch, flat = packed.shape[:-1], packed.reshape(-1, ni).astype(np.float64)
        inputs = (flat[:, None, :] + moves[None]).reshape(-1, ni)  # (B (1 + P), ni)
        control = np.repeat(inputs[:, None, nx:], substeps, axis=1)
        out = pool(inputs[:, :nx], control)[:, -1, 1 : 1 + nx].reshape(flat.shape[0], -1, nx)
        x_next = out[:, 0]
        if centered:
            J = (out[:, 1 : 1 + ni] - out[:, 1 + ni :]) / (2 * eps)  # (B, ni, n_x)
        else:
            J = (out[:, 1:] - out[:, :1]) / eps
        result = np.concatenate([x_next, J.reshape(len(flat), -1)], axis=1)
        return result.reshape(*batch, -1).astype(packed.dtype)

    host = _guarded(host, label, "finite differences through mujoco.rollout")

    def jac(x, u):
        act = (lambda v: v) if ctrl is None else ctrl
        xf = jnp.concatenate(list(x))
        c = act(u).astype(xf.dtype)
        out = host_call(
            host, jax.ShapeDtypeStruct((nx + ni * nx,), xf.dtype), jnp.concatenate([xf, c])
        )
        J = out[nx:].reshape(ni, nx)
        return out[:nx], J[:nx].T, J[nx:].T @ jax.jacfwd(act)(u).astype(xf.dtype)

    return jac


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
