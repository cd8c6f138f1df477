"""The two-link arm of the paper's Section IV-A, simulated by MJX from ``arm.xml``.

A planar two-link pendulum hanging in a vertical plane (gravity on), torques at both joints with
Gaussian noise added before integration. Its hand follows a closed path below the shoulder; the
path is converted to joint space (angles, velocities, accelerations) once, by analytic inverse
kinematics differentiated in time. One pass takes ``period`` steps (500 at 100 Hz: 5 s).

    state s    = (q1, q2, dq1, dq2)                                     n = 4
    control u  = (torque1, torque2)                                     m = 2
    features   = ((q - q*)/a_q, (dq - dq*)/a_v, ddq*/a_a, sin(2 pi t / period))   k = 7
    cost       = 1/2 sum_i Q_i (s_i - s*_i)^2 on the joint angles        (Q = (1, 1, 0, 0))
    S          = each joint driven by its own torque with sign +1

The feature scales a_q, a_v, a_a bring every feature to order one, so the 14 parameters are of
the same order of magnitude (the paper's footnote 4). theta0 is a PD controller.
"""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from pgsd_jax import summaries
from pgsd_jax._checks import check_positive, float_dtype
from pgsd_jax.core import costs
from pgsd_jax.core.policy import pd_theta
from pgsd_jax.core.problem import Problem, Task, make_problem
from pgsd_jax.envs import _mjx
from pgsd_jax.envs.arm import fast
from pgsd_jax.interop.native import native_jacobians, native_step
from pgsd_jax.plotting import paper

XML = Path(__file__).with_name("arm.xml")
BACKENDS = ("mjx", "jax", "native")
L1 = L2 = 0.5  # link lengths in arm.xml (m)
POSITION_UNITS = "m"  # Task.position: the hand in the arm's plane


@dataclasses.dataclass(frozen=True)
class Config:
    """The arm's settings (the [env] table of an arm config)."""

    period: int = 500
    """Steps per pass of the path (at the MJCF's 0.01 s timestep)."""
    center: tuple[float, float] = (0.0, -0.7)
    """Centre of the hand's path (x, z), metres from the shoulder."""
    radii: tuple[float, float] = (0.3, 0.15)
    """Half-widths of the path's ellipse (x, z), metres."""
    wobble: float = 0.06
    """Amplitude of the path's second harmonic in z, metres (makes the loop irregular)."""
    noise_std: float = 0.5
    """Standard deviation of the Gaussian noise on each torque, N m."""
    kp: float = 15.0
    """Initial PD controller's proportional gain, N m / rad."""
    kd: float = 1.0
    """Initial PD controller's derivative gain, N m s / rad."""
    feature_scale: tuple[float, float, float] = (0.1, 0.5, 2.0)
    """Scales (a_q rad, a_v rad/s, a_a rad/s^2) dividing the angle, velocity and acceleration
    features."""
    backend: str = "mjx"
    """Physics: 'mjx' (MuJoCo MJX, the default), 'jax' (the same arm's equations of motion
    written in JAX, envs/arm/fast.py: a verified fast path for large sweeps) or 'native'
    (MuJoCo C through a callback, pgsd_jax.interop.native.native_step; the exact gradient's
    Jacobians by finite differences of MuJoCo C, native_jacobians)."""

    def __post_init__(self):

        check_positive("env.period", self.period, integer=True)
        check_positive("env.kp", self.kp)
        check_positive("env.kd", self.kd)
        if self.noise_std < 0:
            raise ValueError(f"env.noise_std: expected >= 0, got {self.noise_std}")
        for i, a in enumerate(self.feature_scale):
            check_positive(f"env.feature_scale[{i}]", a)
        for i, r in enumerate(self.radii):
            check_positive(f"env.radii[{i}]", r)
        if self.backend not in BACKENDS:
            raise ValueError(f"env.backend: expected one of {BACKENDS}, got {self.backend!r}")


class Params(NamedTuple):
    """model/data0: MJX model and blank data (backend 'mjx'), or fast: the JAX arm's constants
    (backend 'jax'); ref_q, ref_v, ref_a: (period, 2) joint-space path; scale: (3,) feature
    scales."""

    model: object
    data0: object
    fast: object
    ref_q: jax.Array
    ref_v: jax.Array
    ref_a: jax.Array
    scale: jax.Array


def hand_path(cfg: Config, tau):
    """The hand's (x, z) at phase tau in [0, 1): an ellipse with a second harmonic. (2, ...)."""
    a = 2 * np.pi * np.asarray(tau, np.float64)
    x = cfg.center[0] + cfg.radii[0] * np.cos(a)
    z = cfg.center[1] + cfg.radii[1] * np.sin(a) + cfg.wobble * np.sin(2 * a)
    return np.stack([x, z])


def inverse_kinematics(p):
    """Joint angles (q1, q2) that put the hand at p = (x, z); elbow bent with q2 > 0. (2, ...)."""
    x, z = p[0], p[1]
    c2 = (x**2 + z**2 - L1**2 - L2**2) / (2 * L1 * L2)
    q2 = np.arccos(np.clip(c2, -1.0, 1.0))
    q1 = np.arctan2(x, -z) - np.arctan2(L2 * np.sin(q2), L1 + L2 * np.cos(q2))
    return np.stack([q1, q2])


def forward_kinematics(q):
    """Hand position (x, z) for joint angles q (2,) (axis 0 -1 0: q = 0 hangs straight down)."""
    x = L1 * jnp.sin(q[0]) + L2 * jnp.sin(q[0] + q[1])
    z = -L1 * jnp.cos(q[0]) - L2 * jnp.cos(q[0] + q[1])
    return jnp.stack([x, z])


def joint_reference(cfg: Config, dt: float):
    """(q*, dq*, ddq*), each (period, 2): the path in joint space.

    The path is smooth and periodic, so its time derivatives are taken spectrally (FFT), which
    is accurate to rounding for 500 samples of an analytic loop."""
    P = cfg.period
    q = inverse_kinematics(hand_path(cfg, np.arange(P) / P)).T  # (P, 2)
    omega = 2 * np.pi * np.fft.rfftfreq(P, d=dt)
    Qf = np.fft.rfft(q, axis=0)
    dq = np.fft.irfft(1j * omega[:, None] * Qf, n=P, axis=0)
    ddq = np.fft.irfft(-(omega[:, None] ** 2) * Qf, n=P, axis=0)
    return tuple(jnp.asarray(a, float_dtype()) for a in (q, dq, ddq))


def _check_reachable(cfg: Config) -> None:
    r = np.linalg.norm(hand_path(cfg, np.linspace(0, 1, 200, endpoint=False)), axis=0)
    if r.max() >= L1 + L2 - 1e-3 or r.min() <= abs(L1 - L2) + 1e-3:
        raise ValueError(
            f"env.center/radii/wobble: the hand's path leaves the arm's reach "
            f"({abs(L1 - L2):.2f} m < |p| < {L1 + L2:.2f} m); "
            f"it spans {r.min():.3f}..{r.max():.3f} m"
        )


def make_task(backend: str = "mjx") -> Task:
    def init(params, key):
        return (params.ref_q[0], params.ref_v[0])

    def step_mjx(params, x, u):
        q, v = x
        data = params.data0.replace(qpos=q, qvel=v, ctrl=u)
        data = _mjx.mjx().step(params.model, data)
        return (data.qpos, data.qvel)

    def step_jax(params, x, u):
        return fast.step(params.fast, x, u)

    def step_native(params, x, u):
        return _native_step()(x, u)

    step = {"mjx": step_mjx, "jax": step_jax, "native": step_native}[backend]

    def jacobians_native(params, x, u):  # finite differences of MuJoCo C
        return _native_jacobians()(x, u)

    def observe(params, x, t):
        return jnp.concatenate(x)

    def reference(params, t):
        i = t % params.ref_q.shape[0]
        return jnp.concatenate([params.ref_q[i], params.ref_v[i]])

    def features(params, s, t):
        i = t % params.ref_q.shape[0]
        period = params.ref_q.shape[0]
        return jnp.concatenate(
            [
                (s[:2] - params.ref_q[i]) / params.scale[0],
                (s[2:] - params.ref_v[i]) / params.scale[1],
                params.ref_a[i] / params.scale[2],
                jnp.sin(2 * jnp.pi * t / period)[None],
            ]
        )

    def position(params, s, t):
        return forward_kinematics(s[:2])

    jacobians = jacobians_native if backend == "native" else None
    return Task("arm", 4, 2, 7, init, step, observe, reference, features, position,
                jacobians=jacobians)  # fmt: skip


TASKS = {backend: make_task(backend) for backend in BACKENDS}


@functools.cache
def _native_step():

    return native_step(load_native())


@functools.cache
def _native_jacobians():

    return native_jacobians(load_native())


def load_native(cfg: Config | None = None):
    """The native MuJoCo model of the same MJCF (for benchmarks and native loops); the arm's
    MJCF does not depend on its config, taken only for the native loops' common signature."""

    return mujoco.MjModel.from_xml_path(str(XML))


def build(cfg: Config) -> Problem:
    """The arm's Problem with the paper's defaults: H = 5, S = +1 on each joint, PD theta0."""
    _check_reachable(cfg)
    if cfg.backend == "mjx":
        mj_model, model, data0 = _mjx.load(XML)
        fast_params = None
    else:
        mj_model, model, data0 = load_native(), None, None
        fast_params = fast.from_mujoco(mj_model, float_dtype()) if cfg.backend == "jax" else None
    ref_q, ref_v, ref_a = joint_reference(cfg, float(mj_model.opt.timestep))
    scale = jnp.asarray(cfg.feature_scale, float_dtype())
    params = Params(model, data0, fast_params, ref_q, ref_v, ref_a, scale)
    # u = -kp (q - q*) - kd (dq - dq*); features hold the deviations divided by their scales.
    theta0 = pd_theta(
        rows_p=(0, 1),
        rows_d=(2, 3),
        gains_p=(cfg.kp * cfg.feature_scale[0],) * 2,
        gains_d=(cfg.kd * cfg.feature_scale[1],) * 2,
        k=7,
        m=2,
    )
    S = np.array([[1, 0], [0, 1], [1, 0], [0, 1]], np.float32)
    return make_problem(
        TASKS[cfg.backend],
        costs.quadratic(),
        H=5,
        params=params,
        cost_params={"Q": jnp.array([1.0, 1.0, 0.0, 0.0]), "R": jnp.zeros(2, float_dtype())},
        S=S,
        theta0=theta0,
        noise_std=cfg.noise_std,
        diverge_cost=10.0,
    )


def figures(out, cfg) -> None:
    """The paper's Fig. 4 and 5 and summary.md for a run (``pgsd run`` calls this); the
    summary's last pass is one evaluation pass, ``period`` steps (or the run, if shorter)."""
    paper.figures(out, cfg.seeds)
    summaries.write_summary(out, min(cfg.steps, cfg.env.period))
