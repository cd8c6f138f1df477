"""Native MuJoCo C called from jitted JAX: the plumbing every native callback shares.

:func:`host_call` calls a NumPy function from jitted code (a ``buffer_callback`` on the CPU; under
``jax.vmap`` once for all seeds); :class:`_Pool` runs a batch of open-loop rollouts of one model
in one ``mujoco.rollout`` call, multi-threaded when the call is large enough; :func:`_checked` is
the callbacks' copy of the model (no auto-reset, no sensors); a failure inside a callback is
recorded as a :class:`NativeError` naming the model (:func:`guarded`), which
:func:`callback_failure` recovers from the ``jax.errors.JaxRuntimeError`` JAX raises in its place.
The callbacks themselves: :mod:`pgsd_jax.interop.native` (the step) and
:mod:`pgsd_jax.interop.native_jacobians` (its derivatives).
"""

from __future__ import annotations

import copy
import threading
from collections.abc import Callable

import jax
import mujoco
import numpy as np
from jax.experimental.buffer_callback import buffer_callback
from mujoco import rollout

from pgsd_jax._checks import cores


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


def guarded(host: Callable, label: str, what: str) -> Callable:
    """``host`` with any exception it raises turned into a recorded :class:`NativeError` that
    names ``what`` failed on the model ``label`` (:func:`callback_failure` finds it again in
    the error JAX raises); wrap a host function with it before :func:`host_call`."""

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
