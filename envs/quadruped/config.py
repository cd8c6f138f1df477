"""The quadruped's settings: the ``[env]`` table of a quadruped config, checked on creation."""

from __future__ import annotations

import dataclasses

import numpy as np

from pgsd_jax._checks import check_positive
from pgsd_jax.envs.quadruped import jump

BACKENDS = ("mjx", "native")


@dataclasses.dataclass(frozen=True)
class Config:
    """The quadruped's settings (the [env] table of a quadruped config)."""

    step_height: float = 0.12
    """Height of each step, m (the torso's ground clearance is 0.135 m)."""
    step_gap: float = 0.04
    """Distance from the front foot to the riser at the start, m."""
    height: float = 0.16
    """Height of the torso centre in the start stance and during the shift, m."""
    shift_range: tuple[float, float] = (0.08, 0.16)
    """Range of the torso centre's start position ahead of the hind feet, m (uniform)."""
    speed_range: tuple[float, float] = (0.0, 0.2)
    """Range of the start's forward velocity, m/s (uniform)."""
    flip_pitch: float = 1.2
    """A jump whose pitch exceeds this (rad) flipped backward."""
    pitch_target: float = 0.5
    """p*, the pitch the l1 cost measures the error from (rad); used by the exact gradient."""
    hand_shift: float = 0.03
    """The hand-coded policy theta0: this fixed shift (m) whatever the state."""
    feature_center: tuple[float, float] = (0.13, 0.1)
    """c: centres of the COM-shift (m) and velocity (m/s) features."""
    feature_scale: tuple[float, float] = (0.03, 0.1)
    """a: scales of the COM-shift (m) and velocity (m/s) features (order-one features)."""
    eval_steps: int = 20
    """Trials of each fixed-theta evaluation run of ``pgsd run``."""
    survey_trials: int = 10
    """``pgsd run`` replays this many first trials of each PGSD seed to measure the exact
    gradient through contact (gradients.npz); 0 skips it."""
    t_shift: float = 0.3
    """Duration of the weight shift, s."""
    t_kick: float = 0.0564
    """Duration of the front legs' push-off that starts the lift, s."""
    t_lift: float = 0.2076
    """Duration of each front-leg move (fold up, reach), s."""
    t_push: float = 0.1723
    """Duration of the hind legs' push, s."""
    t_reach: float = 0.2412
    """Time from the lift to the start of the front legs' reach, s."""
    t_jump: float = 1.4
    """Time from the lift to the end of the trial (the outcome is read then), s: long enough
    for the robot to settle. At 0.7 s a jump that pitched too far was often still tipping back
    at the end, neither flipped nor on the tread, and was read as "did not clear", so the sign
    rule shifted more after it (on every start of a 10-start grid, between its success band
    and its flips); at 1.4 s those jumps have flipped and every start's outcomes are ordered:
    did not clear < success < flipped in u (``python scripts/quadruped_band.py``)."""
    push: tuple[float, float] = (0.0324, -0.5299)
    """Hind (hip, knee) targets of the push, rad."""
    kick: tuple[float, float] = (-0.8397, -0.1707)
    """Front (hip, knee) targets of the push-off, rad."""
    tuck: tuple[float, float] = (2.0291, 2.0846)
    """Front (hip, knee) folded up, rad."""
    reach: tuple[float, float] = (0.1747, 1.0401)
    """Front (hip, knee) reaching onto the step, rad: the foot 10 cm ahead of and 12 cm below
    the hip in the torso's frame (``jump.leg_ik((0.10, -0.12), +1)``), so that it comes down
    on the tread. (The earlier (1.6509, 0.8074) held the foot 7.7 cm above the hip: its
    "successes" were the torso's nose landing on the tread, the foot hovering.)"""
    servo_kp: float = 80.0
    """Position servo stiffness, N m / rad."""
    servo_kv: float = 1.5
    """Position servo damping, N m s / rad."""
    servo_force: float = 3.6
    """Servo torque limit, N m (per sagittal leg, i.e. per pair of legs)."""
    joint_damping: float = 0.18
    """Viscous damping of the leg joints, N m s / rad (the geared motors' drag: with it the
    legs cannot throw the body off the ground)."""
    iterations: int = 4
    """Constraint solver iterations (MuJoCo opt.iterations)."""
    ls_iterations: int = 8
    """Line-search iterations (MuJoCo opt.ls_iterations)."""
    backend: str = "mjx"
    """Physics of the jumps: 'mjx' (MuJoCo MJX, the default) or 'native' (MuJoCo C through a
    callback, :func:`pgsd_jax.envs.quadruped.task.simulate_native`, the same model and solver
    settings: model-free methods only). The two do not jump alike here (MJX's implicitfast
    integrator differs from native MuJoCo's: peak pitch a median 0.015 rad apart), so their
    results are not interchangeable."""

    def __post_init__(self):

        for name in (
            "step_height", "step_gap", "height", "flip_pitch", "pitch_target", "t_shift",
            "t_kick", "t_lift", "t_push", "t_reach", "t_jump", "servo_kp", "servo_force",
        ):  # fmt: skip
            check_positive(f"env.{name}", getattr(self, name))
        for name in ("eval_steps", "iterations", "ls_iterations"):
            check_positive(f"env.{name}", getattr(self, name), integer=True)
        if self.backend not in BACKENDS:
            raise ValueError(f"env.backend: expected one of {BACKENDS}, got {self.backend!r}")
        if not isinstance(self.survey_trials, int) or self.survey_trials < 0:
            raise ValueError(
                f"env.survey_trials: expected an integer >= 0, got {self.survey_trials!r}"
            )
        for name in ("shift_range", "speed_range"):
            lo, hi = _pair(name, getattr(self, name))
            if not lo <= hi:
                raise ValueError(f"env.{name}: expected [low, high] with low <= high, got {lo, hi}")
        for name in ("push", "kick", "tuck", "reach", "feature_center"):
            _pair(name, getattr(self, name))
        for i, a in enumerate(_pair("feature_scale", self.feature_scale)):
            check_positive(f"env.feature_scale[{i}]", a)
        for name in ("servo_kv", "joint_damping"):
            if getattr(self, name) < 0:
                raise ValueError(f"env.{name}: expected >= 0, got {getattr(self, name)}")
        if self.hand_shift < 0:
            raise ValueError(f"env.hand_shift: expected >= 0, got {self.hand_shift}")
        if self.height + 0.025 > 2 * jump.L + jump.FOOT_R:
            raise ValueError(f"env.height: expected < {2 * jump.L:.3f} m, got {self.height}")

    @property
    def script(self) -> jump.Script:
        return jump.Script(
            t_shift=self.t_shift,
            t_kick=self.t_kick,
            t_lift=self.t_lift,
            t_push=self.t_push,
            t_reach=self.t_reach,
            t_jump=self.t_jump,
            height=self.height,
            push_hip=self.push[0],
            push_knee=self.push[1],
            kick=tuple(self.kick),
            tuck=tuple(self.tuck),
            reach=tuple(self.reach),
        )


def _pair(name, value) -> tuple[float, float]:
    if np.shape(value) != (2,):
        raise ValueError(f"env.{name}: expected 2 numbers, got {value!r}")
    return float(value[0]), float(value[1])
