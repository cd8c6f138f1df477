"""Whether the actuators can drive the reference, and the bias force along it. Native MuJoCo C
(``mj_inverse``, ``mj_forward``), NumPy; nothing here compiles.

Inverse dynamics along the reference, with the tracked joints at (q*, dq*, ddq*) and every other
joint held at its start (qpos0, zero velocity and acceleration):

    tau(t) = qfrc_inverse = M(q*) ddq* + qfrc_bias(q*, dq*) - qfrc_passive - qfrc_constraint

(gravity, Coriolis, joint damping, springs and armature included), per tracked joint, against
the generalised force its driven actuators can give together, [T_lo, T_hi] (a motor's gain x
ctrlrange x gear, a servo's forcerange x gear where it is limited, unbounded otherwise; the
joint's actuatorfrcrange where limited: :func:`envs.mjcf.actuators.force_interval`). The
reference fits if every tau_j(t) lies inside (1 - margin) [T_lo, T_hi] and every servo's setpoint
w(t) inside its ctrlrange (or actrange). ``env.feasible = "scale"`` multiplies the generated
motion's amplitude by the largest s in (0, 1] that fits (bisection: tau is not linear in s, gravity
depends on the pose); ``"check"`` refuses a reference that does not fit, naming the joint, the
step, the torque needed and the torque available.

The bias force along the reference, b(t) = qfrc_bias(q*, dq*), is the gravity compensation
feature of motors (gravity and Coriolis forces, as ``mj_rne`` without acceleration); gravity acts
on joint j where qfrc_bias(q*, 0) (gravity alone) is not zero along the reference.
"""

from __future__ import annotations

from typing import NamedTuple

import mujoco
import numpy as np

from pgsd_jax.envs.mjcf import actuators as actuators_lib

GRAVITY_TOL = 1e-9
"""|qfrc_bias(q*, 0)| (N m or N) above which gravity acts on a tracked joint."""


def _set_pose(data, qpos0, st, q, v=None, a=None) -> None:
    """``data`` at the start (zero velocity and acceleration) with the tracked joints at (q, v,
    a)."""
    data.qpos[:] = qpos0
    data.qpos[st.qadr] = q
    data.qvel[:] = 0.0
    data.qacc[:] = 0.0
    if v is not None:
        data.qvel[st.dadr] = v
    if a is not None:
        data.qacc[st.dadr] = a


def inverse_torque(mj_model, qpos0, st, ref_q, ref_v, ref_a) -> np.ndarray:
    """tau (P, nj): ``mj_inverse``'s generalised force on each tracked joint along the
    reference (module docstring)."""
    out = np.empty(ref_q.shape)
    data = mujoco.MjData(mj_model)
    for t in range(ref_q.shape[0]):
        _set_pose(data, qpos0, st, ref_q[t], ref_v[t], ref_a[t])
        mujoco.mj_inverse(mj_model, data)
        out[t] = data.qfrc_inverse[st.dadr]
    return out


def bias_torque(mj_model, qpos0, st, ref_q, ref_v) -> tuple[np.ndarray, np.ndarray]:
    """(b (P, nj) = qfrc_bias(q*, dq*) on the tracked joints, gravity (nj,) bool: whether
    gravity acts on each one along the reference)."""
    b, g = np.empty(ref_q.shape), np.zeros(ref_q.shape[1])
    data = mujoco.MjData(mj_model)
    for t in range(ref_q.shape[0]):
        _set_pose(data, qpos0, st, ref_q[t])
        mujoco.mj_forward(mj_model, data)
        g = np.maximum(g, np.abs(data.qfrc_bias[st.dadr]))
        data.qvel[st.dadr] = ref_v[t]
        mujoco.mj_forward(mj_model, data)
        b[t] = data.qfrc_bias[st.dadr]
    return b, g > GRAVITY_TOL


def torque_limits(mj_model, st) -> np.ndarray:
    """(2, nj): [T_lo; T_hi], the generalised force the driven actuators on each tracked joint
    can give together (module docstring); +-inf where unlimited."""
    nj = len(st.joints)
    lims = np.zeros((2, nj))
    for i, a in enumerate(st.actuators):
        lo, hi = actuators_lib.force_interval(mj_model, int(a), st.info[i])
        lims[:, st.act_joint[i]] += (lo, hi)
    for i, j in enumerate(st.joints):
        if mj_model.jnt_actfrclimited[j]:
            flo, fhi = mj_model.jnt_actfrcrange[j]
            lims[0, i], lims[1, i] = max(lims[0, i], flo), min(lims[1, i], fhi)
    return lims


class Fit(NamedTuple):
    """How far a reference is from fitting. ratio: the largest tau_j(t) / limit over joints and
    steps (<= 1 fits); joint, step: where; need, limit: the torque there and the limit on its
    side (after the margin); setpoint: None, or (actuator name, step, setpoint, (lo, hi)) of
    the first servo setpoint outside its range."""

    ratio: float
    joint: int
    step: int
    need: float
    limit: float
    setpoint: tuple | None

    @property
    def fits(self) -> bool:
        return self.ratio <= 1.0 and self.setpoint is None


def fit(mj_model, qpos0, st, ref_q, ref_v, ref_a, margin: float) -> Fit:
    """The :class:`Fit` of the reference (P, nj) tables, with ``margin`` (0 <= margin < 1)."""
    tau = inverse_torque(mj_model, qpos0, st, ref_q, ref_v, ref_a)
    lims = (1.0 - margin) * torque_limits(mj_model, st)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(tau > 0, tau / lims[1], np.where(tau < 0, tau / lims[0], 0.0))
    ratio = np.where(np.isnan(ratio) | (ratio < 0), np.inf, ratio)  # a side with no force
    ratio = np.where(tau == 0, 0.0, ratio)
    t, j = np.unravel_index(int(np.argmax(ratio)), ratio.shape)
    limit = lims[1, j] if tau[t, j] > 0 else lims[0, j]
    setpoint = None
    for i, a in enumerate(st.actuators):
        act = st.info[i]
        r = actuators_lib.setpoint_range(mj_model, int(a), act)
        if r is None:
            continue
        y = (ref_q if act.kind == "position" else ref_v)[:, st.act_joint[i]]
        w = act.kappa * y + act.offset
        out = np.flatnonzero((w < r[0] - 1e-12) | (w > r[1] + 1e-12))
        if out.size:
            name = actuators_lib.actuator_name(mj_model, int(a))
            setpoint = (name, int(out[0]), float(w[out[0]]), (float(r[0]), float(r[1])))
            break
    return Fit(float(ratio[t, j]), int(j), int(t), float(tau[t, j]), float(limit), setpoint)


def largest_scale(evaluate, first: Fit | None = None, iterations: int = 20) -> tuple[float, Fit]:
    """(s, its Fit): the largest s in [0, 1] whose reference fits, by bisection; ``evaluate(s)
    -> Fit`` builds and checks the reference with its amplitude scaled by s (``first``: its Fit
    at s = 1, if known). s = 1 if it fits as it is; s = 0 and the Fit at s = 0 where not even
    the centre fits."""
    full = evaluate(1.0) if first is None else first
    if full.fits:
        return 1.0, full
    zero = evaluate(0.0)
    if not zero.fits:
        return 0.0, zero
    lo, hi, best = 0.0, 1.0, zero
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        f = evaluate(mid)
        if f.fits:
            lo, best = mid, f
        else:
            hi = mid
    return lo, best


def unit(mj_model, j: int) -> str:
    """'N m' for a hinge joint, 'N' for a slide."""
    return "N" if int(mj_model.jnt_type[j]) == int(mujoco.mjtJoint.mjJNT_SLIDE) else "N m"


def describe(mj_model, st, f: Fit, margin: float) -> str:
    """The reason a reference does not fit, in words (joint, step, torque needed and available;
    or the servo setpoint outside its range)."""
    if f.ratio > 1.0:
        j = st.joints[f.joint]
        u = unit(mj_model, int(j))
        full = f.limit / (1.0 - margin) if margin < 1 else f.limit
        side = "at most" if f.need > 0 else "at least"
        return (
            f"inverse dynamics along it (mj_inverse, gravity included) asks joint "
            f"{st.names[f.joint]!r} for {f.need:.4g} {u} at step {f.step}, where its actuators "
            f"give {side} {full:.4g} {u} (ctrlrange x gear, forcerange), of which "
            f"env.feasible_margin = {margin:g} leaves {f.limit:.4g} {u} to the reference"
        )
    name, step, w, (lo, hi) = f.setpoint
    return (
        f"servo {name} would need the setpoint {w:.4g} at step {step}, outside its range "
        f"[{lo:.4g}, {hi:.4g}]"
    )
