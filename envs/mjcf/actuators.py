"""How the generic MJCF task reads each actuator: its kind, its dynamics, and what it can give.
Plain NumPy and MuJoCo C; nothing here compiles.

MuJoCo's actuator a on a hinge or slide joint j (length L_a = gear_a q_j, dL_a = gear_a dq_j):

    force_a  = gain_a w_a + b0_a + b1_a L_a + b2_a dL_a          (gaintype fixed, biastype
    torque_j = sum_a gear_a force_a                                affine or none)
    w_a      = ctrl_a                     (dyntype none)
               act_a, d act/dt = (ctrl_a - act_a) / tau        (filter, filterexact)
               act_a, d act/dt = ctrl_a                        (integrator)

Kinds: a **motor** (b1 = b2 = 0: force = gain w + b0), a **position servo** (b1 < 0: the force
pulls L towards its setpoint), a **velocity servo** (b1 = 0, b2 < 0). A servo fed the
reference y*(t) (q* for a position servo, dq* for a velocity servo) holds it where its force
vanishes: w = kappa_a y* + offset_a, kappa_a = -b_a gear_a / gain_a (b = b1 or b2), offset_a =
-b0_a / gain_a (for ``<position kp>``: kappa = gear, offset = 0, the setpoint is gear * q*).
With integrator dynamics the control is the rate of w: ctrl = kappa_a dy*/dt, and the
activation starts at w(0). A motor with integrator dynamics is refused (its start would need
the rate of a PD torque, which no feature holds); muscles and user types too.
"""

from __future__ import annotations

from typing import NamedTuple

import mujoco
import numpy as np

A = mujoco.mjtObj.mjOBJ_ACTUATOR
_DYN = {
    int(mujoco.mjtDyn.mjDYN_NONE): "none",
    int(mujoco.mjtDyn.mjDYN_FILTER): "filter",
    int(mujoco.mjtDyn.mjDYN_FILTEREXACT): "filter",
    int(mujoco.mjtDyn.mjDYN_INTEGRATOR): "integrator",
}
_DYN_NAMES = {int(v): k[6:].lower() for k, v in mujoco.mjtDyn.__members__.items()}  # mjDYN_
_GAIN_NAMES = {int(v): k[7:].lower() for k, v in mujoco.mjtGain.__members__.items()}  # mjGAIN_
_BIAS_NAMES = {int(v): k[7:].lower() for k, v in mujoco.mjtBias.__members__.items()}  # mjBIAS_
KINDS = ("motor", "position", "velocity")


def actuator_name(mj_model, a: int) -> str:
    """'NAME' (quoted) or '#a (unnamed)'."""
    name = mujoco.mj_id2name(mj_model, A, a)
    return repr(name) if name else f"#{a} (unnamed)"


class Actuator(NamedTuple):
    """One actuator as the task drives it (module docstring). kind: 'motor' | 'position' |
    'velocity'; dyn: 'none' | 'filter' | 'integrator'; gear, gain: its gear[0] and gainprm[0];
    kappa, offset: a servo's setpoint map w = kappa y* + offset (a motor: 0 and -b0 / gain, the
    control that cancels its constant bias)."""

    kind: str
    dyn: str
    gear: float
    gain: float
    kappa: float
    offset: float


def read(mj_model, a: int, field: str = "env.xml") -> Actuator:
    """Actuator ``a`` of ``mj_model`` (its transmission is checked elsewhere). ValueError naming
    the actuator for a gain that is not fixed, a muscle or user bias or dynamics, a servo
    without a gain or one that pushes away from its setpoint, and a motor with integrator
    dynamics."""
    name = actuator_name(mj_model, a)
    gaintype, biastype = int(mj_model.actuator_gaintype[a]), int(mj_model.actuator_biastype[a])
    dyntype = int(mj_model.actuator_dyntype[a])
    gain = float(mj_model.actuator_gainprm[a, 0])
    gear = float(mj_model.actuator_gear[a, 0])
    fixed = gaintype == int(mujoco.mjtGain.mjGAIN_FIXED) or (
        gaintype == int(mujoco.mjtGain.mjGAIN_AFFINE)
        and not np.any(mj_model.actuator_gainprm[a, 1:3])
    )
    if not fixed:
        raise ValueError(
            f"{field}: actuator {name} has gaintype {_GAIN_NAMES.get(gaintype, gaintype)!r} "
            "with a gain that depends on its length or velocity; expected a fixed gain "
            "(motor, position, velocity or general with gaintype 'fixed')"
        )
    if dyntype not in _DYN:
        raise ValueError(
            f"{field}: actuator {name} has dyntype {_DYN_NAMES.get(dyntype, dyntype)!r}; "
            "expected 'none', 'filter', 'filterexact' or 'integrator'"
        )
    b0, b1, b2 = (float(v) for v in mj_model.actuator_biasprm[a, :3])
    if biastype == int(mujoco.mjtBias.mjBIAS_NONE):
        b0 = b1 = b2 = 0.0
    elif biastype != int(mujoco.mjtBias.mjBIAS_AFFINE):
        raise ValueError(
            f"{field}: actuator {name} has biastype {_BIAS_NAMES.get(biastype, biastype)!r}; "
            "expected 'none' (a motor) or 'affine' (a position or velocity servo)"
        )
    kind = "position" if b1 != 0 else "velocity" if b2 != 0 else "motor"
    dyn = _DYN[dyntype]
    if biastype == int(mujoco.mjtBias.mjBIAS_AFFINE) and gain == 0:
        raise ValueError(
            f"{field}: actuator {name} is a servo (biastype 'affine') without a gain "
            "(gainprm[0] = 0: a <position> kp or <velocity> kv of 0): its control moves nothing"
        )
    if kind == "motor":
        if gear * gain == 0:
            raise ValueError(f"{field}: actuator {name} has gear * gain = 0")
        if dyn == "integrator":
            raise ValueError(
                f"{field}: actuator {name} is a motor with integrator dynamics (its control is "
                "the rate of its force); the PD start would need the rate of a PD torque, which "
                "no feature holds. Supported: motors without dynamics or with a filter, servos "
                "with any of them"
            )
        return Actuator(kind, dyn, gear, gain, 0.0, -b0 / gain)
    b = b1 if kind == "position" else b2
    what = f"a {kind} servo (biastype 'affine', biasprm[{1 if kind == 'position' else 2}] != 0)"
    if gear == 0:
        raise ValueError(f"{field}: actuator {name} has gear 0")
    if b > 0:
        raise ValueError(
            f"{field}: actuator {name} is {what} whose bias pushes away from its setpoint "
            f"(biasprm[{1 if kind == 'position' else 2}] = {b:.4g} > 0); expected a restoring "
            "servo (a negative bias term, as <position>/<velocity> write)"
        )
    return Actuator(kind, dyn, gear, gain, -b * gear / gain, -b0 / gain)


def parse_hold(mj_model, hold: tuple) -> tuple[np.ndarray, np.ndarray]:
    """(ids (nh,), ctrl (nh,)) of the held actuators ``hold`` = ((NAME, value), ...).
    ValueError naming ``env.hold`` for an unknown actuator, a value outside a limited
    actuator's ctrlrange, or a hold of every actuator."""
    ids, values = [], []
    for name, value in hold:
        a = mujoco.mj_name2id(mj_model, A, name)
        if a < 0:
            names = [mujoco.mj_id2name(mj_model, A, i) for i in range(mj_model.nu)]
            raise ValueError(
                f"env.hold: no actuator named {name!r} in the model (actuators: {names})"
            )
        lo, hi = mj_model.actuator_ctrlrange[a]
        if mj_model.actuator_ctrllimited[a] and not lo <= value <= hi:
            raise ValueError(
                f"env.hold.{name}: expected a control inside its ctrlrange [{lo:.4g}, {hi:.4g}], "
                f"got {value}"
            )
        ids.append(a)
        values.append(float(value))
    if len(ids) == mj_model.nu:
        raise ValueError(
            f"env.hold: holds every actuator of the model ({[n for n, _ in hold]}); the task "
            "needs at least one to drive"
        )
    return np.asarray(ids, np.int64), np.asarray(values, np.float64)


def force_interval(mj_model, a: int, act: Actuator) -> tuple[float, float]:
    """(lo, hi) of the generalised force actuator ``a`` can put on its joint, gear included:
    a motor's gain x ctrlrange (x actrange with a filter), a servo unbounded; each inside its
    forcerange where forcelimited. +-inf where nothing limits it."""
    lo, hi = -np.inf, np.inf
    if act.kind == "motor":
        ranges = []
        if mj_model.actuator_ctrllimited[a]:
            ranges.append(mj_model.actuator_ctrlrange[a])
        if act.dyn == "filter" and mj_model.actuator_actlimited[a]:
            ranges.append(mj_model.actuator_actrange[a])
        for r in ranges:  # force = gain w + b0 with w inside every range
            f = act.gain * np.asarray(r, np.float64) - act.gain * act.offset
            lo, hi = max(lo, f.min()), min(hi, f.max())
    if mj_model.actuator_forcelimited[a]:
        flo, fhi = mj_model.actuator_forcerange[a]
        lo, hi = max(lo, flo), min(hi, fhi)
    ends = act.gear * np.array([lo, hi])
    with np.errstate(invalid="ignore"):
        ends = np.nan_to_num(ends, nan=0.0)
    return float(ends.min()), float(ends.max())


def setpoint_range(mj_model, a: int, act: Actuator) -> tuple[float, float] | None:
    """(lo, hi) that limits a servo's setpoint w: its ctrlrange (no dynamics or a filter) or
    actrange (an integrator, whose activation is the setpoint), or None if unlimited (and for
    motors)."""
    if act.kind == "motor":
        return None
    if act.dyn == "integrator":
        return tuple(mj_model.actuator_actrange[a]) if mj_model.actuator_actlimited[a] else None
    return tuple(mj_model.actuator_ctrlrange[a]) if mj_model.actuator_ctrllimited[a] else None
