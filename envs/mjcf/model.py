"""Reading an MJCF for the generic task: where the file is, which joints are tracked, how each
actuator drives them. Plain NumPy and MuJoCo C; nothing here compiles.

    driven actuator a on joint j(a):  d (generalised force on j) / d ctrl_a = G_a
                                      G_a = gear_a * gainprm_a[0]    (fixed gain; a servo's kp
                                      or kv, :mod:`envs.mjcf.actuators`)
    S[j(a), a]      = sign(G_a)   (angle row),   S[nj + j(a), a] = sign(G_a)   (velocity row)
    I_j             = 1 / (M^-1)_jj, M = mj_fullM (the PD start's inertia, envs.mjcf.start)

Held actuators (``env.hold``) are not driven: they are no part of u or S, and may transmit
through anything.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import mujoco
import numpy as np

from pgsd_jax.envs.mjcf import actuators as actuators_lib
from pgsd_jax.files import package_file

A = mujoco.mjtObj.mjOBJ_ACTUATOR

_JOINT = (int(mujoco.mjtTrn.mjTRN_JOINT), int(mujoco.mjtTrn.mjTRN_JOINTINPARENT))
_TRN_NAMES = {int(v): k[6:].lower() for k, v in mujoco.mjtTrn.__members__.items()}  # mjTRN_
_JNT_NAMES = {int(v): k[6:].lower() for k, v in mujoco.mjtJoint.__members__.items()}  # mjJNT_
_TRACKABLE = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))


def resolve(path: str, field: str = "env.xml") -> Path:
    """The file named by ``path``: ``PKG:REL`` is REL inside the installed package PKG's folder
    (``gymnasium:envs/mujoco/assets/reacher.xml``, ``envs:arm/arm.xml``); anything else is a
    path (a config file's relative paths are joined to its folder when it is read,
    :func:`pgsd_jax.files.anchored`; others are relative to the working directory). ValueError
    if it is no file."""
    if not isinstance(path, str) or not path:
        raise ValueError(f"{field}: expected the path of an MJCF file, got {path!r}")
    file = package_file(path, field) or Path(path)
    if not file.is_file():
        raise ValueError(f"{field}: no such file {str(file)!r} (from {path!r})")
    return file


def load_mujoco(
    path: str, contacts: bool = True, field: str = "env.xml", sensors: bool = True
) -> mujoco.MjModel:
    """The native model of the MJCF at ``path`` (see :func:`resolve`), contacts disabled unless
    ``contacts``; without ``sensors``, compiled with its ``<sensor>`` elements removed (through
    ``mujoco.MjSpec``: sensors change no dynamics, and MJX refuses some types). ValueError with
    the path and MuJoCo's message if MuJoCo cannot parse it."""
    file = resolve(path, field)
    try:
        if sensors:
            mj_model = mujoco.MjModel.from_xml_path(str(file))
        else:
            spec = mujoco.MjSpec.from_file(str(file))
            for sensor in list(spec.sensors):
                spec.delete(sensor)
            mj_model = spec.compile()
    except ValueError as err:
        raise ValueError(f"{field}: MuJoCo cannot load {str(file)!r}: {err}") from None
    if not contacts:
        mj_model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    return mj_model


def ctrl_range(mj_model) -> tuple[np.ndarray, np.ndarray]:
    """(low (nu,), high (nu,)): the actuators' ctrlrange (+-inf where not limited)."""
    limited = mj_model.actuator_ctrllimited.astype(bool)
    low = np.where(limited, mj_model.actuator_ctrlrange[:, 0], -np.inf)
    high = np.where(limited, mj_model.actuator_ctrlrange[:, 1], np.inf)
    return low, high


def _name(mj_model, kind, i: int) -> str:
    name = mujoco.mj_id2name(mj_model, kind, i)
    return repr(name) if name else f"#{i} (unnamed)"


class Structure(NamedTuple):
    """What the task reads off the model. joints: (nj,) tracked joint ids; qadr, dadr: (nj,)
    their qpos / qvel addresses; names: their names. The m driven actuators (every actuator
    but the held ones, in model order): actuators (m,) their ids; act_joint (m,) the row of
    each one's joint among the tracked ones; G (m,) d force / d ctrl on its joint (gear *
    gain); info: their :class:`envs.mjcf.actuators.Actuator` readings. held (nh,), held_ctrl
    (nh,): the actuators ``env.hold`` keeps at a fixed control, and that control."""

    joints: np.ndarray
    qadr: np.ndarray
    dadr: np.ndarray
    names: tuple[str, ...]
    act_joint: np.ndarray
    G: np.ndarray
    actuators: np.ndarray
    info: tuple[actuators_lib.Actuator, ...]
    held: np.ndarray
    held_ctrl: np.ndarray


def structure(
    mj_model, joints: tuple[str, ...] = (), field: str = "env.xml", hold: tuple = ()
) -> Structure:
    """The tracked joints (``joints`` by name; () = every joint a driven actuator drives, in
    joint order), each driven actuator's joint, gain and kind, and the held actuators
    (``hold`` = ((NAME, ctrl), ...), :func:`envs.mjcf.actuators.parse_hold`). ValueError
    naming the element for a model with no actuators, a driven actuator not on a hinge or slide
    joint (tendon, site, free or ball joint...) or one the task cannot drive
    (:func:`envs.mjcf.actuators.read`), a tracked joint without a driven actuator, or a driven
    actuator on a joint that is not tracked. Held actuators may transmit through anything."""
    J = mujoco.mjtObj.mjOBJ_JOINT
    if mj_model.nu == 0:
        raise ValueError(f"{field}: the model has no actuators; the task needs one per joint")
    held, held_ctrl = actuators_lib.parse_hold(mj_model, hold)
    free = [a for a in range(mj_model.nu) if a not in set(held.tolist())]
    driven, info = [], []
    for a in free:
        trn = int(mj_model.actuator_trntype[a])
        if trn not in _JOINT:
            raise ValueError(
                f"{field}: actuator {_name(mj_model, A, a)} transmits through a "
                f"{_TRN_NAMES.get(trn, trn)}; expected a hinge or slide joint (or hold it at a "
                "fixed control: env.hold)"
            )
        j = int(mj_model.actuator_trnid[a, 0])
        jtype = int(mj_model.jnt_type[j])
        if jtype not in _TRACKABLE:
            raise ValueError(
                f"{field}: actuator {_name(mj_model, A, a)} drives joint {_name(mj_model, J, j)}"
                f", a {_JNT_NAMES.get(jtype, jtype)} joint; expected a hinge or slide joint"
            )
        info.append(actuators_lib.read(mj_model, a, field))
        driven.append(j)
    held_joints = {
        int(mj_model.actuator_trnid[a, 0])
        for a in held
        if int(mj_model.actuator_trntype[a]) in _JOINT
    }
    if joints:
        ids = []
        for name in joints:
            j = mujoco.mj_name2id(mj_model, J, name)
            if j < 0:
                raise ValueError(f"env.joints: no joint named {name!r} in the model")
            if j not in driven:
                why = " the task drives (only held ones, env.hold)" if j in held_joints else ""
                raise ValueError(
                    f"env.joints: joint {name!r} has no actuator{why}; a tracked joint needs one"
                )
            ids.append(j)
        if len(set(ids)) != len(ids):
            raise ValueError(f"env.joints: a joint is listed twice in {list(joints)}")
    else:
        ids = sorted(set(driven))
    for a, j in zip(free, driven, strict=True):
        if j not in ids:
            raise ValueError(
                f"env.joints: actuator {_name(mj_model, A, a)} drives joint "
                f"{_name(mj_model, J, j)}, which is not tracked; add it to env.joints (or hold "
                "the actuator: env.hold)"
            )
    ids = np.asarray(ids, np.int64)
    G = np.asarray([act.gear * act.gain for act in info], np.float64)
    return Structure(
        joints=ids,
        qadr=mj_model.jnt_qposadr[ids].astype(np.int64),
        dadr=mj_model.jnt_dofadr[ids].astype(np.int64),
        names=tuple(mujoco.mj_id2name(mj_model, J, int(j)) or f"#{j}" for j in ids),
        act_joint=np.asarray([int(np.flatnonzero(ids == j)[0]) for j in driven], np.int64),
        G=G,
        actuators=np.asarray(free, np.int64),
        info=tuple(info),
        held=held,
        held_ctrl=held_ctrl,
    )


def structural_S(st: Structure) -> np.ndarray:
    """S (2 nj, m): driven actuator a moves its own joint's angle and velocity with the sign of
    gear * gain (a servo's setpoint too: its bias restores, so d q / d setpoint has the sign of
    gear * kp); every other entry 0 (the paper's "each joint driven by its own control")."""
    nj, nu = len(st.joints), len(st.G)
    S = np.zeros((2 * nj, nu), np.float32)
    for a in range(nu):
        S[st.act_joint[a], a] = S[nj + st.act_joint[a], a] = np.sign(st.G[a])
    return S


def joint_inertia(mj_model, qpos: np.ndarray, st: Structure) -> np.ndarray:
    """(nj,) each tracked joint's effective inertia 1 / (M^-1)_jj at qpos, M = mj_fullM
    (armature included): the inertia joint j feels when the other joints move freely (at most
    M_jj; much less for a light distal joint on a heavy chain, where M_jj would make the PD
    start too stiff)."""
    data = mujoco.MjData(mj_model)
    data.qpos[:] = qpos
    mujoco.mj_forward(mj_model, data)
    M = np.zeros((mj_model.nv, mj_model.nv))
    mujoco.mj_fullM(mj_model, data, M)
    return 1.0 / np.diag(np.linalg.inv(M))[st.dadr]


def spectral_derivatives(q: np.ndarray, dt: float):
    """(dq, ddq) of a periodic sampled path q (P, nj) at step dt, by FFT (as pgsd_jax.envs.arm)."""
    P = q.shape[0]
    omega = 2 * np.pi * np.fft.rfftfreq(P, d=dt)
    Qf = np.fft.rfft(q, axis=0)
    dq = np.fft.irfft(1j * omega[:, None] * Qf, n=P, axis=0)
    ddq = np.fft.irfft(-(omega[:, None] ** 2) * Qf, n=P, axis=0)
    return dq, ddq


def sine_reference(centre, amplitude, phase, period: int, harmonic: float) -> np.ndarray:
    """q* (period, nj): centre_j + amplitude_j g(2 pi (t/period + phase_j)), with
    g(x) = (sin x + harmonic sin 2x) / max|.|, so |q*_j - centre_j| <= amplitude_j."""
    x = 2 * np.pi * (np.arange(period)[:, None] / period + np.asarray(phase)[None, :])
    fine = np.linspace(0, 2 * np.pi, 4096, endpoint=False)
    peak = np.abs(np.sin(fine) + harmonic * np.sin(2 * fine)).max()
    g = (np.sin(x) + harmonic * np.sin(2 * x)) / peak
    return np.asarray(centre)[None, :] + np.asarray(amplitude)[None, :] * g
