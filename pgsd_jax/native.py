"""PGSD on native MuJoCo C: the task's MJCF stepped by ``mujoco.mj_step``, learning from the
trace alone through the ask/tell loop (:mod:`pgsd_jax.asktell`).

Each step, in plain Python around the C simulator:

    s_t = observe(x_t, t);  u_t = agent.act(s_t, t);  ctrl = u_t + w_t;  mj_step;
    agent.observe(s_{t+1})

with the same noise model as the MJX learner (Gaussian on the controls, ``problem.noise_std``)
and, per seed, the very same noise sequence: :func:`pgsd_jax.asktell.learner_noise` reproduces
the learner's key schedule, so seed i here sees the w seed i sees under ``jax.vmap``. Nothing
of the simulator reaches the learner: it gets states, controls, features and references.

A task plugs in by name (``run_native_seeds(problem, "arm", ...)``) when its module has
``load_native(env_config)`` (the native ``MjModel`` of its MJCF under that config) and its
simulator state can be read from ``MjData``: by default x = (qpos, qvel), u written to
``data.ctrl`` and one ``mj_step`` per control step; a task that differs defines
``native_bridge(env_config)`` returning a :class:`Bridge` (the car: three actuators for its two
controls, two physics steps per control step).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import numpy as np

from pgsd_jax.asktell import AskTell, learner_noise
from pgsd_jax.problem import Problem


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


QPOS_QVEL = Bridge(lambda data: (data.qpos.copy(), data.qvel.copy()), _put_qpos_qvel)


def native_model(task: str, env=None):
    """(mj_model, bridge) of the task ``task`` (a name from envs.TASKS) under its env config
    ``env`` (default: the task's ``Config()``), for tasks whose native model depends on it."""
    import envs

    module = envs.load(task)
    if not hasattr(module, "load_native"):
        raise ValueError(
            f"task: {task!r} has no native MuJoCo model (its module defines no load_native())"
        )
    env = module.Config() if env is None else env
    mj_model = module.load_native(env)
    bridge = module.native_bridge(env) if hasattr(module, "native_bridge") else QPOS_QVEL
    return mj_model, bridge


class NativeResult(NamedTuple):
    """One seed on native MuJoCo, laid out like :class:`pgsd_jax.learn.Result`.

    cost: (T,) one-step costs (NaN after divergence); theta: (k, m) final; theta_hist:
    (U, k, m) after each update; diverged: bool; diverged_step: int (-1 if never);
    seconds: wall time of the loop."""

    cost: np.ndarray
    theta: np.ndarray
    theta_hist: np.ndarray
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
        import mujoco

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
        hist = np.zeros((n_updates, *agent.theta.shape))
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
            hist[t // H] = np.asarray(agent.theta)
        if diverged_step >= 0:
            hist[diverged_step // H :] = np.asarray(agent.theta)
        return NativeResult(
            cost=cost,
            theta=np.asarray(agent.theta),
            theta_hist=hist,
            diverged=diverged_step >= 0,
            diverged_step=diverged_step,
            seconds=time.perf_counter() - start,
        )


def run_native_seeds(
    problem: Problem, task: str, keys, n_updates: int, optimizer, env=None
) -> dict:
    """:meth:`NativeLoop.run` for each key in turn (a loop, as on real systems); ``env``: the
    task's env config (default its ``Config()``). Returns a dict of arrays with a leading seeds
    axis: cost (seeds, T), theta, theta_hist, diverged, diverged_step, and seconds (seeds,)."""
    mj_model, bridge = native_model(task, env)
    loop = NativeLoop(problem, mj_model, optimizer, bridge)
    runs = [loop.run(k, n_updates) for k in keys]
    return {f: np.stack([np.asarray(getattr(r, f)) for r in runs]) for f in NativeResult._fields}
