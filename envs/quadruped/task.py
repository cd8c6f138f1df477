"""The quadruped jump task: the MJX and native jump simulation, the Task and its Problem (its
Config in :mod:`envs.quadruped.config`). The maths and the model are described in the package
docstring (envs/quadruped).
"""

from __future__ import annotations

import functools
import threading
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from pgsd_jax._checks import float_dtype
from pgsd_jax.core import costs
from pgsd_jax.core.problem import Problem, Task, make_problem
from pgsd_jax.envs import _mjx
from pgsd_jax.envs.quadruped import jump
from pgsd_jax.envs.quadruped.config import Config
from pgsd_jax.interop.native import guarded, host_call, model_name, native_rollout

XML = Path(__file__).with_name("quadruped.xml")
LEG_JOINTS = ("hind_hip", "hind_knee", "front_hip", "front_knee")
TREAD = 0.5  # depth of the step's tread (m); longer than the robot, so each jump starts on flat


class Params(NamedTuple):
    """model/data0: MJX model and blank data; script: the jump's timing and targets;
    times: (T,) physics step times of one trial; ranges: (2, 2) rows shift_range, speed_range;
    center, scale: (2,) feature centres and scales; step: (2,) riser x and tread height;
    flip_pitch, pitch_target: (); ids: (3,) geom ids of the front foot, the nose and the rear."""

    model: object
    data0: object
    script: jump.Script
    times: jax.Array
    ranges: jax.Array
    center: jax.Array
    scale: jax.Array
    step: jax.Array
    flip_pitch: jax.Array
    pitch_target: jax.Array
    ids: tuple


class Trial(NamedTuple):
    """The task state between trials: the next trial's start (b0, v0) and its features
    feat = (COM shift, forward velocity); the PRNG key that draws later starts; and the last
    trial's signed pitch error e, outcome (-1 before any), peak pitch, start, features and u."""

    start: jax.Array
    feat: jax.Array
    key: jax.Array
    e: jax.Array
    outcome: jax.Array
    peak: jax.Array
    last_start: jax.Array
    last_feat: jax.Array
    last_u: jax.Array


class Jump(NamedTuple):
    """One simulated jump: outcome () int, peak pitch (), the front foot (2,) and the torso's
    nose and rear (2, 2) at the end, (x, z) each, and the trajectory qpos (T, 7) when recorded
    (else None)."""

    outcome: jax.Array
    peak: jax.Array
    foot: jax.Array
    bumpers: jax.Array
    qpos: jax.Array | None


def simulate(params: Params, start, u, record: bool = False) -> Jump:
    """Simulate one jump from start = (b0, v0) (2,) with the backward shift u () in MJX."""
    mjx = _mjx.mjx()
    b0, v0 = start[0], start[1]
    qpos, qvel = jump.stance(b0, v0, params.script.height)
    ctrl = jump.targets(params.script, b0, u, params.times)
    data = params.data0.replace(qpos=qpos, qvel=qvel, ctrl=ctrl[0])

    def body(carry, c):
        data, peak = carry
        data = mjx.step(params.model, data.replace(ctrl=c))
        return (data, jnp.maximum(peak, data.qpos[jump.Q_PITCH])), data.qpos if record else None

    (data, peak), traj = jax.lax.scan(body, (data, qpos[jump.Q_PITCH]), ctrl)
    return _judge(params, peak, _read(params, data.geom_xpos), traj)


def _read(params: Params, geom_xpos) -> jax.Array:
    """(6,) the (x, z) of the front foot, the nose and the rear from MJX's geom_xpos."""
    return jnp.concatenate([geom_xpos[i][::2] for i in params.ids])


def _judge(params: Params, peak, ends, traj) -> Jump:
    """The Jump from its peak pitch and ends (6,): (x, z) of the front foot, nose and rear."""
    foot, bumpers = ends[:2], ends[2:].reshape(2, 2)
    riser, tread = params.step[0], params.step[1]
    outcome = jump.classify(peak, foot, bumpers, riser, tread, params.flip_pitch)
    return Jump(outcome, peak, foot, bumpers, traj)


def native_readout(mj_model) -> Callable:
    """read(qpos (nq,), qvel (nv,)) -> (8,): MuJoCo C's kinematics of a state, what the jump
    reads from MJX's: the robot's centre of mass x (``subtree_com`` of body 1, the whole robot)
    and its velocity (``subtree_linvel``, from ``mj_subtreeVel``), then the (x, z) of the front
    foot, the nose and the rear. A host callback (:func:`pgsd_jax.interop.native.host_call`):
    under ``jax.vmap`` all seeds in one call; it compiles
    no MJX kinematics (which took seconds in every native program)."""
    ids = [mj_model.geom(name).id for name in ("front_foot", "nose", "rear")]
    nq, nv = mj_model.nq, mj_model.nv
    # One MjData behind a lock (devices may call at once). Not one per thread: an MjData kept
    # in a threading.local of XLA's callback thread crashed the process in 2 of 3 runs here.
    data, lock = mujoco.MjData(mj_model), threading.Lock()

    def host(packed):  # packed (..., nq + nv)
        flat = packed.reshape(-1, nq + nv).astype(np.float64)
        out = np.empty((flat.shape[0], 8))
        with lock:
            for i, row in enumerate(flat):
                data.qpos[:], data.qvel[:] = row[:nq], row[nq:]
                for stage in (mujoco.mj_kinematics, mujoco.mj_comPos, mujoco.mj_comVel):
                    stage(mj_model, data)
                mujoco.mj_subtreeVel(mj_model, data)
                out[i, 0], out[i, 1] = data.subtree_com[1, 0], data.subtree_linvel[1, 0]
                out[i, 2:] = data.geom_xpos[ids][:, [0, 2]].ravel()
        return out.reshape(*packed.shape[:-1], 8).astype(packed.dtype)

    host = guarded(host, model_name(mj_model), "the jump's kinematics")

    def read(qpos, qvel):
        packed = jnp.concatenate([qpos, qvel.astype(qpos.dtype)])
        return host_call(host, jax.ShapeDtypeStruct((8,), qpos.dtype), packed)

    return read


def simulate_native(params: Params, start, u, run, read, record: bool = False) -> Jump:
    """:func:`simulate` on native MuJoCo C: ``run`` is a recording
    :func:`pgsd_jax.interop.native.native_rollout` of the same model, which steps the whole jump
    in one C call (all seeds at once under vmap), and ``read`` its :func:`native_readout`. Read
    like MJX's: the peak over the states after each step, the feet where the last step's
    kinematics put them (before its integration)."""
    qpos, qvel = jump.stance(start[0], start[1], params.script.height)
    traj, _ = run(qpos, qvel, jump.targets(params.script, start[0], u, params.times))
    peak = jnp.maximum(qpos[jump.Q_PITCH], traj[:, jump.Q_PITCH].max())
    last = traj[-2] if traj.shape[0] > 1 else qpos
    ends = read(last, jnp.zeros_like(qvel))[2:]
    return _judge(params, peak, ends, traj if record else None)


def signed_error(params: Params, outcome, peak):
    """e from a jump's outcome and peak pitch: 0, -|p - p*| (did not clear), +|p - p*| (flipped)."""
    sign = jnp.where(outcome == jump.SUCCESS, 0.0, jnp.where(outcome == jump.FLIPPED, 1.0, -1.0))
    return sign * jnp.abs(peak - params.pitch_target)


def sample_start(params: Params, key) -> jax.Array:
    """A random start (b0, v0), uniform in the configured ranges. (2,)."""
    lo, hi = params.ranges[:, 0], params.ranges[:, 1]
    return lo + (hi - lo) * jax.random.uniform(key, (2,))


def start_features(params: Params, start) -> jax.Array:
    """(COM shift ahead of the hind foot (m), COM forward velocity (m/s)) of a start, by MJX's
    kinematics (the velocity by forward mode along the stance's qvel). (2,)."""
    mjx = _mjx.mjx()
    qpos, qvel = jump.stance(start[0], start[1], params.script.height)

    def com_x(q):
        data = mjx.kinematics(params.model, params.data0.replace(qpos=q))
        return mjx.com_pos(params.model, data).subtree_com[1, 0]  # body 1: the whole robot

    com, dcom = jax.jvp(com_x, (qpos,), (qvel,))
    return jnp.stack([com, dcom])  # the hind foot is at x = 0


def start_features_native(params: Params, start, read) -> jax.Array:
    """:func:`start_features` by MuJoCo C's kinematics (``read``: :func:`native_readout`). (2,)."""
    qpos, qvel = jump.stance(start[0], start[1], params.script.height)
    return read(qpos, qvel)[:2]


def _new_trial(describe, params, key, e, outcome, peak, last_start, last_feat, last_u) -> Trial:
    key, k_start = jax.random.split(key)
    start = sample_start(params, k_start)
    feat = describe(params, start)
    return Trial(start, feat, key, e, outcome, peak, last_start, last_feat, last_u)


def make_task(simulator=simulate, describe=start_features) -> Task:
    """The quadruped's Task; ``simulator(params, start, u)`` runs one jump and
    ``describe(params, start)`` gives a start's features (both MJX's by default)."""

    def init(params, key):
        key = jax.random.key_data(key) if jnp.issubdtype(key.dtype, jax.dtypes.prng_key) else key
        z = jnp.zeros((), float_dtype())
        zz = jnp.zeros(2, float_dtype())
        return _new_trial(describe, params, key, z, jnp.int32(-1), z, zz, zz, z)

    def step(params, x, u):
        result = simulator(params, x.start, u[0])
        e = signed_error(params, result.outcome, result.peak)
        return _new_trial(
            describe, params, x.key, e, result.outcome, result.peak, x.start, x.feat, u[0]
        )

    def observe(params, x, t):
        return jnp.concatenate([x.e[None], x.feat])

    def reference(params, t):
        return jnp.zeros(3, float_dtype())

    def features(params, s, t):
        return jnp.concatenate([(s[1:] - params.center) / params.scale, jnp.ones(1, s.dtype)])

    def info(params, x):
        return {
            "outcome": x.outcome,
            "peak_pitch": x.peak,
            "pitch_error": x.e,
            "u": x.last_u,
            "start": x.last_start,
            "start_features": x.last_feat,
        }

    return Task(
        "quadruped", 3, 1, 3, init, step, observe, reference, features, position=None, info=info
    )


TASK = make_task()


@functools.cache
def native_task(cfg: Config) -> Task:
    """The Task with its jumps on native MuJoCo C (``env.backend = "native"``)."""

    mj_model = load_native(cfg)
    run, read = native_rollout(mj_model, record=True), native_readout(mj_model)
    return make_task(
        functools.partial(simulate_native, run=run, read=read),
        functools.partial(start_features_native, read=read),
    )


def load_native(cfg: Config):
    """The native MuJoCo model with the config's step, servos and solver settings, compiled
    from the MJCF edited as a spec (``mujoco.MjSpec``), so that the quantities MuJoCo derives
    at compile time follow the edits: resizing the step in a compiled model left its bounding
    box (``geom_aabb``) at the MJCF's 8 cm, and native MuJoCo's collision pass then found no
    contact on the top 4 cm of a 12 cm step (a foot or nose on the tread fell through it;
    MJX, which does not read the box, did not)."""

    spec = mujoco.MjSpec.from_file(str(XML))
    step = spec.geom("step")
    riser = jump.STANCE + cfg.step_gap
    step.size = [TREAD / 2, 0.15, cfg.step_height / 2]
    step.pos = [riser + TREAD / 2, 0.0, cfg.step_height / 2]
    for actuator in spec.actuators:
        actuator.gainprm[0] = cfg.servo_kp
        actuator.biasprm[1] = -cfg.servo_kp
        actuator.biasprm[2] = -cfg.servo_kv
        actuator.forcerange = [-cfg.servo_force, cfg.servo_force]
    for joint in spec.joints:
        if joint.name in LEG_JOINTS:
            joint.damping = [cfg.joint_damping, 0.0, 0.0]  # the linear coefficient
    spec.option.iterations = cfg.iterations
    spec.option.ls_iterations = cfg.ls_iterations
    return spec.compile()


def make_params(cfg: Config) -> Params:
    """The Params pytree of a config (MJX model built from the native one)."""
    native = load_native(cfg)
    model = _mjx.mjx().put_model(native)
    dt = float(native.opt.timestep)
    n = int(round((cfg.t_shift + cfg.t_jump) / dt))
    f = float_dtype()
    ids = tuple(native.geom(name).id for name in ("front_foot", "nose", "rear"))
    return Params(
        model=model,
        data0=_mjx.mjx().make_data(model),
        script=jax.tree.map(lambda a: jnp.asarray(a, f), cfg.script),
        times=jnp.arange(n, dtype=f) * dt,
        ranges=jnp.asarray([cfg.shift_range, cfg.speed_range], f),
        center=jnp.asarray(cfg.feature_center, f),
        scale=jnp.asarray(cfg.feature_scale, f),
        step=jnp.asarray([jump.STANCE + cfg.step_gap, cfg.step_height], f),
        flip_pitch=jnp.asarray(cfg.flip_pitch, f),
        pitch_target=jnp.asarray(cfg.pitch_target, f),
        ids=ids,
    )


def build(cfg: Config) -> Problem:
    """The quadruped's Problem: H = 1, the l1 pitch cost, S = (1, 0, 0)^T, a hand-coded theta0."""
    return make_problem(
        TASK if cfg.backend == "mjx" else native_task(cfg),
        costs.l1(),
        H=1,
        params=make_params(cfg),
        cost_params={"W": jnp.asarray([1.0, 0.0, 0.0], float_dtype())},
        S=np.array([[1.0], [0.0], [0.0]]),
        theta0=np.array([[0.0], [0.0], [cfg.hand_shift]]),
        noise_std=0.0,
        diverge_cost=1e6,
    )
