"""Any MuJoCo model as a tracking task: its actuated joints follow a smooth periodic motion.

The MJCF names everything: the tracked joints (default: every hinge or slide joint an actuator
drives), one control per actuator (u = data.ctrl, MuJoCo clamps it to ctrlrange), and the
signed derivative, read off each actuator's gear and gain. With nj tracked joints, nu actuators:

    state s    = (q, dq) of the tracked joints                              n = 2 nj
    control u  = data.ctrl, one per actuator                                m = nu
    features   = ((q - q*)/a_q, (dq - dq*)/a_v, ddq*/a_a, sin(2 pi t / P) [, 1])
                                                                            k = 3 nj + 1 [+ 1]
    cost       = 1/2 sum_j Q (q_j - q*_j)^2, Q = 1 / (the PD start's mean one-step cost)
    S[j(a), a] = S[nj + j(a), a] = sign(gear_a * gain_a)      (each joint moved by its own
                                                               actuator; every other entry 0),
                 column a scaled by |theta0's P entry| sqrt(2 C0) with s_scale = "pd"
    theta0     = PD: torque_j = -I_j w^2 (q_j - q*_j) - 2 zeta I_j w (dq_j - dq*_j),
                 w = 2 pi pd_frequency, I_j = 1 / (M^-1)_jj with M = mj_fullM at the start,
                 divided by gear * gain

The reference q*_j(t) = c_j + A_j g(2 pi (t/P + phase_j)), g = (sin x + h sin 2x)/max, around
the keyframe (or qpos0) moved inside the joint's range, A_j a fraction of the range (or a table
of q* from a file); dq*, ddq* are its spectral derivatives, as the arm's. The feature scales
come from the reference itself (a_q = deviation * A, a_v = deviation * max|dq*|,
a_a = max|ddq*|), so every feature is of order one on any model. See docs/tasks/mjcf.md.
"""

from __future__ import annotations

import dataclasses
import functools
import warnings
from pathlib import Path
from typing import ClassVar, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from pgsd_jax._checks import check_positive, float_dtype
from pgsd_jax.core import costs
from pgsd_jax.core.problem import Problem, Task, make_problem
from pgsd_jax.envs import _mjx
from pgsd_jax.envs.mjcf import model as mjcf_model
from pgsd_jax.envs.mjcf.model import load_mujoco, resolve, structural_S, structure
from pgsd_jax.interop.native import native_jacobians, native_step

BACKENDS = ("mjx", "native")
__all__ = [
    "Config",
    "build",
    "load_native",
    "make_task",
    "structural_S",
    "structure",
    "xla_flags",
]


@dataclasses.dataclass(frozen=True)
class Config:
    """The [env] table of an ``task = "mjcf"`` config."""

    PATH_FIELDS: ClassVar[tuple[str, ...]] = ("xml", "reference")
    """Fields naming files: in a config file, relative paths are relative to its folder."""

    xml: str = "pgsd_jax.envs:arm/arm.xml"
    """The MJCF: a path (in a config file, relative to the file's folder) or PKG:REL, REL
    inside the installed package PKG (``gymnasium:envs/mujoco/assets/reacher.xml``)."""
    joints: tuple[str, ...] = ()
    """Tracked joints by name; empty: every hinge/slide joint an actuator drives."""
    keyframe: str = ""
    """Keyframe whose qpos is the motion's centre and the other joints' start; empty: qpos0."""
    contacts: bool = True
    """False disables contacts (MuJoCo's contact flag): faster, and enough for free-swinging
    limbs."""
    period: int = 500
    """Steps (model timesteps) per pass of the generated reference."""
    amplitude_fraction: float = 0.25
    """Amplitude of a limited joint's motion as a fraction of half its range (0 < f < 0.9)."""
    unlimited_amplitude: float = 0.5
    """Amplitude of an unlimited joint's motion (rad or m)."""
    amplitude: tuple[float, ...] = ()
    """Per tracked joint amplitude (rad or m), overriding the two above; empty: from them."""
    phase: tuple[float, ...] = ()
    """Per tracked joint phase, in periods; empty: joint i of nj at i / nj."""
    harmonic: float = 0.3
    """Relative amplitude of the reference's second harmonic (0: a pure sine)."""
    reference: str = ""
    """A .npy or .csv table (P, nj) of q* at the model's timestep (path as ``xml``), used
    instead of the generated motion; P replaces ``period``."""
    deviation: float = 0.2
    """Feature scales a_q, a_v as this fraction of each joint's amplitude and peak speed."""
    feature_scale: tuple[float, ...] = ()
    """(a_q, a_v, a_a) for every joint, overriding the scales from the reference; empty: from
    the reference."""
    constant_feature: bool = True
    """Append a constant feature 1 (k = 3 nj + 2); false: k = 3 nj + 1, as the arm."""
    pd_frequency: float = 2.0
    """PD start's natural frequency f (Hz): Kp_j = I_j (2 pi f)^2, I_j = 1 / (M^-1)_jj."""
    pd_damping: float = 1.0
    """PD start's damping ratio zeta: Kd_j = 2 zeta I_j (2 pi f)."""
    pd_gains: tuple[float, ...] = ()
    """(Kp, Kd) joint-space gains (N m/rad, N m s/rad) for every joint, overriding the inertia
    rule; empty: the rule."""
    noise_std: float = 0.05
    """Standard deviation of the Gaussian noise on each control, in ctrl units."""
    normalize_cost: bool = True
    """Divide Q by the PD start's mean one-step cost over one period (native MuJoCo, noise
    seed 0), so a step size carries over between models; false: Q = 1."""
    s_scale: str = "pd"
    """Magnitudes of S's entries (their signs are always sign(gear * gain)): 'sign' gives the
    paper's +-1; 'pd' scales actuator a's column by |theta0's proportional entry| * sqrt(2 C0)
    (C0 the PD start's mean cost), so each actuator's update is in its own PD units and one
    step size serves models whose gears and inertias differ by orders of magnitude."""
    diverge_cost: float = 1000.0
    """A one-step cost above this marks a seed diverged (in Q's units)."""
    H: int = 5
    """Horizon: steps per update."""
    backend: str = "mjx"
    """Physics: 'mjx' (MuJoCo MJX, differentiable) or 'native' (MuJoCo C through a callback,
    pgsd_jax.interop.native.native_step; the exact gradient's Jacobians by finite differences of
    MuJoCo C, native_jacobians; no lqr)."""

    def __post_init__(self):
        check_positive("env.period", self.period, integer=True)
        check_positive("env.H", self.H, integer=True)
        check_positive("env.unlimited_amplitude", self.unlimited_amplitude)
        check_positive("env.deviation", self.deviation)
        check_positive("env.pd_frequency", self.pd_frequency)
        check_positive("env.diverge_cost", self.diverge_cost)
        if not 0 < self.amplitude_fraction < 0.9:
            raise ValueError(
                f"env.amplitude_fraction: expected 0 < f < 0.9, got {self.amplitude_fraction}"
            )
        for name in ("pd_damping", "noise_std", "harmonic"):
            if getattr(self, name) < 0:
                raise ValueError(f"env.{name}: expected >= 0, got {getattr(self, name)}")
        for i, a in enumerate(self.amplitude):
            check_positive(f"env.amplitude[{i}]", a)
        if self.feature_scale:
            if len(self.feature_scale) != 3:
                raise ValueError(
                    f"env.feature_scale: expected 3 numbers (a_q, a_v, a_a) or [], "
                    f"got {list(self.feature_scale)}"
                )
            for i, a in enumerate(self.feature_scale):
                check_positive(f"env.feature_scale[{i}]", a)
        if self.pd_gains:
            if len(self.pd_gains) != 2:
                raise ValueError(
                    f"env.pd_gains: expected 2 numbers (Kp, Kd) or [], got {list(self.pd_gains)}"
                )
            check_positive("env.pd_gains[0]", self.pd_gains[0])
            if self.pd_gains[1] < 0:
                raise ValueError(f"env.pd_gains[1]: expected >= 0, got {self.pd_gains[1]}")
        if self.s_scale not in ("sign", "pd"):
            raise ValueError(f"env.s_scale: expected 'sign' or 'pd', got {self.s_scale!r}")
        if self.backend not in BACKENDS:
            raise ValueError(f"env.backend: expected one of {BACKENDS}, got {self.backend!r}")
        resolve(self.xml)  # a missing file is an error when the config is read


class Params(NamedTuple):
    """model/data0: MJX model and blank data (None on 'native'); qpos0, qvel0: the full start
    state (nq,), (nv,); ref_q, ref_v, ref_a: (P, nj) reference; scale: (3, nj) feature
    scales (a_q, a_v, a_a)."""

    model: object
    data0: object
    qpos0: jax.Array
    qvel0: jax.Array
    ref_q: jax.Array
    ref_v: jax.Array
    ref_a: jax.Array
    scale: jax.Array


class Spec(NamedTuple):
    """Everything :func:`build` reads off the model and config, in NumPy (no JAX compile)."""

    mj_model: object
    st: mjcf_model.Structure
    qpos0: np.ndarray
    ref_q: np.ndarray
    ref_v: np.ndarray
    ref_a: np.ndarray
    scale: np.ndarray
    S: np.ndarray
    theta0: np.ndarray


def load_native(cfg: Config) -> mujoco.MjModel:
    """The native MuJoCo model of ``cfg.xml``, contacts as ``cfg.contacts`` says."""
    return load_mujoco(cfg.xml, cfg.contacts)


def _start_qpos(mj_model, cfg: Config) -> np.ndarray:
    if not cfg.keyframe:
        return np.array(mj_model.qpos0, np.float64)
    k = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_KEY, cfg.keyframe)
    if k < 0:
        raise ValueError(f"env.keyframe: no keyframe named {cfg.keyframe!r} in {cfg.xml}")
    return np.array(mj_model.key_qpos[k], np.float64)


def _reference(mj_model, st, qpos0, cfg: Config) -> tuple[np.ndarray, np.ndarray]:
    """(q* (P, nj), amplitude (nj,)) inside the joints' ranges."""
    nj = len(st.joints)
    lo, hi = mj_model.jnt_range[st.joints].T
    limited = mj_model.jnt_limited[st.joints].astype(bool) & (hi > lo)
    if cfg.reference:
        file = resolve(cfg.reference, "env.reference")
        try:
            q = np.load(file) if file.suffix == ".npy" else np.loadtxt(file, delimiter=",", ndmin=2)
        except (OSError, ValueError) as err:
            raise ValueError(f"env.reference: cannot read {str(file)!r}: {err}") from None
        q = np.asarray(q, np.float64)
        if q.ndim != 2 or q.shape[1] != nj or q.shape[0] < 4:
            raise ValueError(
                f"env.reference: expected a table (P >= 4, nj={nj} joints {list(st.names)}), "
                f"got shape {q.shape}"
            )
        for i in np.flatnonzero(limited):
            out = np.flatnonzero((q[:, i] < lo[i]) | (q[:, i] > hi[i]))
            if out.size:
                r = int(out[0])
                raise ValueError(
                    f"env.reference: row {r} puts joint {st.names[i]!r} at {q[r, i]:.4g}, "
                    f"outside its range [{lo[i]:.4g}, {hi[i]:.4g}] ({out.size} rows outside)"
                )
        if not np.isfinite(q).all():
            raise ValueError(f"env.reference: {str(file)!r} holds non-finite values")
        return q, np.maximum(np.abs(q - q.mean(0)).max(0), 1e-6)
    if cfg.amplitude and len(cfg.amplitude) != nj:
        raise ValueError(
            f"env.amplitude: expected {nj} numbers (joints {list(st.names)}), "
            f"got {list(cfg.amplitude)}"
        )
    if cfg.phase and len(cfg.phase) != nj:
        raise ValueError(
            f"env.phase: expected {nj} numbers (joints {list(st.names)}), got {list(cfg.phase)}"
        )
    half = np.where(limited, (hi - lo) / 2, 0.0)
    if cfg.amplitude:
        amp = np.asarray(cfg.amplitude, np.float64)
    else:
        amp = np.where(limited, cfg.amplitude_fraction * half, cfg.unlimited_amplitude)
    margin = 0.05 * (hi - lo)
    centre = qpos0[st.qadr].copy()
    for i in np.flatnonzero(limited):
        if amp[i] + margin[i] > half[i]:
            raise ValueError(
                f"env.amplitude[{i}]: {amp[i]:.4g} does not fit joint {st.names[i]!r}'s range "
                f"[{lo[i]:.4g}, {hi[i]:.4g}] (at most {half[i] - margin[i]:.4g})"
            )
        centre[i] = np.clip(centre[i], lo[i] + amp[i] + margin[i], hi[i] - amp[i] - margin[i])
    phase = np.asarray(cfg.phase, np.float64) if cfg.phase else np.arange(nj) / nj
    return mjcf_model.sine_reference(centre, amp, phase, cfg.period, cfg.harmonic), amp


def pd_gains(mj_model, st, qpos, cfg: Config) -> tuple[np.ndarray, np.ndarray]:
    """(Kp, Kd), each (nj,), joint-space gains of the PD start at ``qpos`` (module docstring)."""
    nj = len(st.joints)
    if cfg.pd_gains:
        return np.full(nj, float(cfg.pd_gains[0])), np.full(nj, float(cfg.pd_gains[1]))
    M = mjcf_model.joint_inertia(mj_model, qpos, st)
    w = 2 * np.pi * cfg.pd_frequency
    return M * w**2, 2 * cfg.pd_damping * M * w


def _start(qpos0, st, ref_q) -> np.ndarray:
    """The full qpos at the reference's start: qpos0 with the tracked joints at q*(0)."""
    start = np.array(qpos0, np.float64)
    start[st.qadr] = ref_q[0]
    return start


def _pd_theta(mj_model, st, qpos, scale, cfg: Config, k: int) -> np.ndarray:
    """theta0 (k, nu) of the PD start (module docstring), in feature units."""
    nj, nu = len(st.joints), len(st.G)
    kp, kd = pd_gains(mj_model, st, qpos, cfg)
    count = np.bincount(st.act_joint, minlength=nj)
    theta = np.zeros((k, nu), np.float32)
    for a in range(nu):
        j = st.act_joint[a]
        theta[j, a] = -kp[j] * scale[0, j] / (count[j] * st.G[a])
        theta[nj + j, a] = -kd[j] * scale[1, j] / (count[j] * st.G[a])
    return theta


def _features_np(spec_scale, ref_q, ref_v, ref_a, q, v, t, constant: bool) -> np.ndarray:
    P = ref_q.shape[0]
    i = t % P
    parts = [
        (q - ref_q[i]) / spec_scale[0],
        (v - ref_v[i]) / spec_scale[1],
        ref_a[i] / spec_scale[2],
        [np.sin(2 * np.pi * t / P)],
    ]
    return np.concatenate(parts + ([[1.0]] if constant else []))


def pd_start_cost(spec: Spec, cfg: Config, steps: int | None = None) -> float:
    """Mean one-step cost 1/2 sum_j (q_j - q*_j)^2 of theta0 over ``steps`` (default one
    period) on native MuJoCo with the config's control noise (NumPy seed 0). ValueError if
    the PD start is unstable there."""
    m = spec.mj_model
    st = spec.st
    P = spec.ref_q.shape[0]
    steps = P if steps is None else steps
    data = mujoco.MjData(m)
    data.qpos[:] = spec.qpos0
    data.qpos[st.qadr] = spec.ref_q[0]
    data.qvel[:] = 0.0
    data.qvel[st.dadr] = spec.ref_v[0]
    rng = np.random.default_rng(0)
    total, worst = 0.0, 0.0
    for t in range(steps):
        q, v = data.qpos[st.qadr], data.qvel[st.dadr]
        e = q - spec.ref_q[t % P]
        total += 0.5 * float(e @ e)
        worst = max(worst, float(np.abs(e).max()))
        phi = _features_np(
            spec.scale, spec.ref_q, spec.ref_v, spec.ref_a, q, v, t, cfg.constant_feature
        )
        data.ctrl[:] = phi @ spec.theta0 + cfg.noise_std * rng.standard_normal(m.nu)
        mujoco.mj_step(m, data)
    mean = total / steps
    span = float((spec.ref_q.max(0) - spec.ref_q.min(0)).max())
    if not np.isfinite(mean) or not worst <= span:
        kp, kd = pd_gains(m, st, _start(spec.qpos0, st, spec.ref_q), cfg)
        gains = ", ".join(
            f"{n} Kp {p:.3g} Kd {d:.3g}" for n, p, d in zip(st.names, kp, kd, strict=True)
        )
        raise ValueError(
            f"env.pd_frequency: the PD start does not track on {cfg.xml}: its largest "
            f"deviation over {steps} steps is {worst:.3g}, more than the reference's largest "
            f"swing {span:.3g} (joint-space gains: {gains}); change env.pd_frequency / "
            "env.pd_damping or set env.pd_gains"
        )
    return mean


def spec(cfg: Config) -> Spec:
    """The model's structure, reference, scales, S and theta0 (NumPy; nothing compiles).
    ValueError naming the element for any model the task cannot drive."""
    mj_model = load_native(cfg)
    st = structure(mj_model, cfg.joints)
    biased = np.flatnonzero(mj_model.actuator_biastype != int(mujoco.mjtBias.mjBIAS_NONE))
    if biased.size:
        a = int(biased[0])
        name = mujoco.mj_id2name(mj_model, mujoco.mjtObj.mjOBJ_ACTUATOR, a) or f"#{a}"
        raise ValueError(
            f"env.xml: actuator {name!r} is a servo (a position or velocity actuator, biastype "
            "not 'none'); S reads its gain's sign (envs.mjcf.structural_S), but the PD start and "
            "the features assume motors (force = gear * ctrl)"
        )
    qpos0 = _start_qpos(mj_model, cfg)
    ref_q, amp = _reference(mj_model, st, qpos0, cfg)
    dt = float(mj_model.opt.timestep)
    ref_v, ref_a = mjcf_model.spectral_derivatives(ref_q, dt)
    nj = len(st.joints)
    if cfg.feature_scale:
        scale = np.broadcast_to(np.asarray(cfg.feature_scale, np.float64)[:, None], (3, nj))
    else:
        tiny = 1e-6
        scale = np.stack(
            [
                cfg.deviation * amp,
                cfg.deviation * np.maximum(np.abs(ref_v).max(0), tiny),
                np.maximum(np.abs(ref_a).max(0), tiny),
            ]
        )
    k = 3 * nj + 1 + int(cfg.constant_feature)
    theta0 = _pd_theta(mj_model, st, _start(qpos0, st, ref_q), scale, cfg, k)
    return Spec(mj_model, st, qpos0, ref_q, ref_v, ref_a, np.array(scale), structural_S(st), theta0)


@functools.cache
def _native_step(cfg: Config):
    return native_step(load_native(cfg))


@functools.cache
def _native_jacobians(cfg: Config):
    return native_jacobians(load_native(cfg))


def xla_flags(cfg: Config) -> tuple[str, ...]:
    """XLA flags this model's MJX step needs, to be set before JAX starts (``pgsd`` does):
    ``--xla_cpu_use_fusion_emitters=false`` for a kinematic tree 6 or more bodies deep
    (:mod:`envs._mjx`: 60 -> 2.2 ms per step on the Pusher). None on ``backend = "native"``."""
    return _mjx.xla_flags(load_native(cfg)) if cfg.backend == "mjx" else ()


def make_task(st: mjcf_model.Structure, k: int, constant: bool, step_fn) -> Task:
    """The Task over x = (qpos, qvel) of the whole model; s = the tracked joints' (q, dq).
    ``step_fn(params, x, u) -> x``: the physics."""
    qadr, dadr = np.asarray(st.qadr), np.asarray(st.dadr)
    nj, nu = len(qadr), len(st.G)

    def init(params, key):
        qpos = params.qpos0.at[qadr].set(params.ref_q[0])
        qvel = params.qvel0.at[dadr].set(params.ref_v[0])
        return (qpos, qvel)

    def observe(params, x, t):
        return jnp.concatenate([x[0][qadr], x[1][dadr]])

    def reference(params, t):
        i = t % params.ref_q.shape[0]
        return jnp.concatenate([params.ref_q[i], params.ref_v[i]])

    def features(params, s, t):
        i = t % params.ref_q.shape[0]
        period = params.ref_q.shape[0]
        parts = [
            (s[:nj] - params.ref_q[i]) / params.scale[0],
            (s[nj:] - params.ref_v[i]) / params.scale[1],
            params.ref_a[i] / params.scale[2],
            jnp.sin(2 * jnp.pi * t / period)[None],
        ]
        if constant:
            parts.append(jnp.ones((1,), s.dtype))
        return jnp.concatenate(parts)

    return Task("mjcf", 2 * nj, nu, k, init, step_fn, observe, reference, features)


def _step_mjx(params, x, u):
    q, v = x
    data = params.data0.replace(qpos=q, qvel=v, ctrl=u)
    data = _mjx.mjx().step(params.model, data)
    return (data.qpos, data.qvel)


def build(cfg: Config) -> Problem:
    """The Problem of the MJCF ``cfg.xml`` (module docstring). Every check of the model runs
    first, in NumPy; MJX compiles nothing here (the model is only put on the device)."""
    sp = spec(cfg)
    st, mj_model = sp.st, sp.mj_model
    nj = len(st.joints)
    S = sp.S
    if cfg.normalize_cost or cfg.s_scale == "pd":
        c0 = max(pd_start_cost(sp, cfg), 1e-12)
    Q = 1.0 / c0 if cfg.normalize_cost else 1.0
    if cfg.s_scale == "pd":
        p_gain = np.abs(sp.theta0[:nj]).max(0)  # (nu,) each actuator's proportional gain
        S = S * np.float32(np.sqrt(2 * c0)) * p_gain[None, :].astype(np.float32)
    if cfg.backend == "mjx":
        missing = _mjx.missing_flags(_mjx.xla_flags(mj_model))
        if missing:
            warnings.warn(
                f"{cfg.xml}: a kinematic tree {_mjx.tree_depth(mj_model)} bodies deep; XLA:CPU "
                f"runs its MJX step tens to thousands of times slower without {missing[0]} "
                "(envs._mjx). Set it in XLA_FLAGS before JAX starts (the pgsd command does).",
                stacklevel=2,
            )
        m = _mjx.mjx()
        try:
            model = m.put_model(mj_model)
        except NotImplementedError as err:
            raise ValueError(
                f"env.xml: MJX does not support a feature of {cfg.xml}: {err or type(err).__name__}"
                "; env.backend = 'native' runs it (MuJoCo C) for every method but lqr (the "
                "exact gradient by finite differences of MuJoCo C)"
            ) from None
        data0 = m.make_data(model)
        step, jacobians = _step_mjx, None
    else:
        model = data0 = None
        native, native_jac = _native_step(cfg), _native_jacobians(cfg)

        def step(params, x, u):
            return native(x, u)

        def jacobians(params, x, u):  # finite differences of MuJoCo C
            return native_jac(x, u)

    dtype = float_dtype()
    params = Params(
        model,
        data0,
        jnp.asarray(sp.qpos0, dtype),
        jnp.zeros(mj_model.nv, dtype),
        *(jnp.asarray(a, dtype) for a in (sp.ref_q, sp.ref_v, sp.ref_a, sp.scale)),
    )
    k = sp.theta0.shape[0]
    task = make_task(st, k, cfg.constant_feature, step)._replace(jacobians=jacobians)
    return make_problem(
        task,
        costs.quadratic(),
        H=cfg.H,
        params=params,
        cost_params={
            "Q": jnp.concatenate([jnp.full(nj, Q, dtype), jnp.zeros(nj, dtype)]),
            "R": jnp.zeros(len(st.G), dtype),
        },
        S=S,
        theta0=sp.theta0,
        noise_std=cfg.noise_std,
        diverge_cost=cfg.diverge_cost,
    )


def display_name(cfg: Config) -> str:
    """The model's name for titles: its MJCF file's name without the extension ("ant")."""
    return Path(str(cfg.xml).partition(":")[2] or str(cfg.xml)).stem
