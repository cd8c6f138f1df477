"""The jump's physics pieces: leg kinematics, start stances, the scripted joint targets, outcomes.

Sagittal plane, x forward, z up, angles counter-clockwise in the x-z view (nose up, foot
forward). A leg is two links of length L from its hip (at +-HIP_X along the torso); with hip
angle q_h from straight down and knee angle q_k,

    foot - hip = R(pitch) (L sin q_h + L sin(q_h + q_k), -L cos q_h - L cos(q_h + q_k)),

and the inverse takes q_k = +-acos((r^2 - 2 L^2) / (2 L^2)): the front knee bends backward
(q_k > 0, like an elbow), the hind knee forward (q_k < 0).

The manoeuvre, open loop (position servos track these joint targets), for a start stance with
the torso centre b0 ahead of the hind foot and a control u:

    shift  [0, t_shift]           the torso moves back to b0 - u over planted feet (smoothstep)
    lift   [t_shift, + t_lift]    the front leg folds up; the hind leg pushes (hip back, knee out)
    reach  [t_shift + t_reach, ]  the front leg reaches forward and down onto the step
    end    t_shift + t_jump       the outcome is read

Outcome: FLIPPED when the pitch ever exceeds flip_pitch; otherwise SUCCESS when the front foot
ends resting on the step's tread and the torso does not, else NOT_CLEARED. Resting is read from
the geometry at the end (MJX's contact data holds every candidate pair, active or not):

    foot on the tread   x_foot > riser  and  |z_foot - FOOT_R - tread| <= CONTACT_TOL
    torso on the tread  for a bumper sphere (nose, rear) past the riser,
                        z - BUMPER_R - tread <= CONTACT_TOL

CONTACT_TOL (4 mm, a third of the foot's radius) covers the solver's resting penetration (at
most 2.8 mm on the successes of a 2,280-jump survey on native MuJoCo); a foot hovering above
the tread, or a torso resting its nose on the tread, is not a success.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

L = 0.09  # thigh and shin length (m), quadruped.xml
HIP_X = 0.12  # hips at +-HIP_X from the torso centre (m)
FOOT_R = 0.012  # foot sphere radius (m)
BUMPER_R = 0.02  # radius of the torso's end spheres, nose and rear (m)
CONTACT_TOL = 0.004  # a sphere within this of the tread surface rests on it (m)
STANCE = 2 * HIP_X  # hind foot at x = 0, front foot at x = STANCE at the start (m)

SUCCESS, NOT_CLEARED, FLIPPED = 0, 1, 2
OUTCOMES = ("success", "did not clear", "flipped")

# qpos = (x, z, pitch, hind_hip, hind_knee, front_hip, front_knee); ctrl = the 4 leg targets.
Q_PITCH = 2


class Script(NamedTuple):
    """Timing (s) and joint targets (rad) of the open-loop jump; a pytree of floats."""

    t_shift: float
    t_kick: float
    t_lift: float
    t_push: float
    t_reach: float
    t_jump: float
    height: float  # torso centre height during the shift (m)
    push_hip: float  # hind hip target of the push (rad)
    push_knee: float  # hind knee target of the push (rad)
    kick: tuple  # front (hip, knee) of the push-off that starts the lift
    tuck: tuple  # front (hip, knee) folded up
    reach: tuple  # front (hip, knee) reaching onto the step


def rot(a, v):
    """Rotate the 2-D vector v (2,) counter-clockwise by a."""
    c, s = jnp.cos(a), jnp.sin(a)
    return jnp.stack([c * v[0] - s * v[1], s * v[0] + c * v[1]])


def leg_fk(q_h, q_k):
    """Foot minus hip in the torso frame, (2,)."""
    return L * jnp.stack([jnp.sin(q_h) + jnp.sin(q_h + q_k), -jnp.cos(q_h) - jnp.cos(q_h + q_k)])


def leg_ik(p, knee_sign):
    """(q_h, q_k) putting the foot at p (2,) from the hip (torso frame); knee_sign = sign q_k."""
    c2 = (p[0] ** 2 + p[1] ** 2 - 2 * L**2) / (2 * L**2)
    q_k = knee_sign * jnp.arccos(jnp.clip(c2, -1.0 + 1e-6, 1.0 - 1e-6))
    q_h = jnp.arctan2(p[0], -p[1]) - jnp.arctan2(L * jnp.sin(q_k), L + L * jnp.cos(q_k))
    return q_h, q_k


def stance_legs(body_x, body_z, pitch):
    """Joint angles (4,) with the hind foot at (0, FOOT_R), the front at (STANCE, FOOT_R)."""
    body = jnp.stack([body_x, body_z])
    out = []
    for hip_x, foot_x, sign in ((-HIP_X, 0.0, -1.0), (HIP_X, STANCE, 1.0)):
        hip = body + rot(pitch, jnp.stack([hip_x, 0.0 * body_x]))
        foot = jnp.stack([foot_x + 0.0 * body_x, FOOT_R + 0.0 * body_x])
        out.extend(leg_ik(rot(-pitch, foot - hip), sign))
    return jnp.stack(out)


def stance(b0, v0, height):
    """(qpos (7,), qvel (7,)) of the start: torso at (b0, height), level, moving forward at v0
    with both feet planted (joint velocities from differentiating the stance's kinematics)."""

    def qpos(bx):
        legs = stance_legs(bx, height, 0.0 * bx)
        return jnp.concatenate([jnp.stack([bx, height + 0.0 * bx, 0.0 * bx]), legs])

    q, dq = jax.jvp(qpos, (b0,), (jnp.ones_like(b0),))
    return q, v0 * dq


def smoothstep(a):
    a = jnp.clip(a, 0.0, 1.0)
    return a * a * (3 - 2 * a)


def targets(script: Script, b0, u, times):
    """Joint targets (T, 4) at the given times (T,) for a start b0 and a backward shift u."""
    kick, tuck, reach = (jnp.asarray(a) for a in (script.kick, script.tuck, script.reach))
    push = jnp.stack([script.push_hip, script.push_knee])

    def at(t):
        shift = smoothstep(t / script.t_shift)
        legs = stance_legs(b0 - u * shift, script.height, 0.0)
        t_jump = t - script.t_shift
        kicked = smoothstep(t_jump / script.t_kick)
        lift = smoothstep((t_jump - script.t_kick) / script.t_lift)
        drive = smoothstep(t_jump / script.t_push)
        hind = (1 - drive) * legs[:2] + drive * push
        r = smoothstep((t_jump - script.t_reach) / script.t_lift)
        up = (1 - r) * tuck + r * reach
        front = (1 - kicked) * legs[2:] + kicked * ((1 - lift) * kick + lift * up)
        return jnp.concatenate([hind, front])

    return jax.vmap(at)(times)


def classify(pitch_max, foot_end, bumpers_end, step_x, step_h, flip_pitch):
    """Outcome of a jump: FLIPPED, SUCCESS or NOT_CLEARED (int32).

    pitch_max: () the largest pitch reached; foot_end: (2,) front foot centre (x, z) at the
    end; bumpers_end: (2, 2) the torso's nose and rear sphere centres at the end; step_x: the
    riser's x; step_h: tread height. Success: the front foot rests on the tread (its centre past
    the riser, its bottom within CONTACT_TOL of the tread surface) and neither end of the torso
    does (module docstring)."""
    foot_on = (foot_end[0] > step_x) & (jnp.abs(foot_end[1] - FOOT_R - step_h) <= CONTACT_TOL)
    bumpers_end = jnp.asarray(bumpers_end)
    torso_on = jnp.any(
        (bumpers_end[:, 0] > step_x) & (bumpers_end[:, 1] - BUMPER_R - step_h <= CONTACT_TOL)
    )
    return jnp.where(
        pitch_max > flip_pitch, FLIPPED, jnp.where(foot_on & ~torso_on, SUCCESS, NOT_CLEARED)
    ).astype(jnp.int32)
