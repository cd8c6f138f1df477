"""The two-link arm's equations of motion written directly in JAX: a verified fast path.

Lagrangian dynamics of a planar two-link pendulum (hinges about the same horizontal axis):

    M(q) ddq + c(q, dq) + g(q) = tau
    M11 = I1 + I2 + m1 c1^2 + m2 (l1^2 + c2^2 + 2 l1 c2 cos q2)
    M12 = I2 + m2 (c2^2 + l1 c2 cos q2),   M22 = I2 + m2 c2^2
    c   = m2 l1 c2 sin q2 * (-(2 dq1 dq2 + dq2^2), dq1^2)
    g   = G (m1 c1 sin q1 + m2 (l1 sin q1 + c2 sin(q1 + q2)),  m2 c2 sin(q1 + q2))

with masses m, centre-of-mass distances c and inertias I about each centre of mass read from the
same MJCF through MuJoCo (so the two backends simulate the same arm), integrated like MuJoCo's
Euler integrator (semi-implicit: dq' = dq + h ddq, q' = q + h dq'). A hand-written model exists
because MJX's general-purpose pipeline costs about 20-30x more per step for this tiny system;
MJX stays the default and this path is checked against it (tests/test_arm.py).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np


class FastParams(NamedTuple):
    """m (2,), c (2,) centre-of-mass distances, I (2,) inertias about the axis, l1, gravity,
    timestep: all scalars or (2,) arrays."""

    m: jax.Array
    c: jax.Array
    I: jax.Array
    l1: jax.Array
    gravity: jax.Array
    timestep: jax.Array


def from_mujoco(mj_model, dtype) -> FastParams:
    """Read the arm's constants from its MjModel; ValueError if it is not the planar two-link
    arm this model assumes (identity inertia frames, hinges about -y, no damping/armature)."""
    if mj_model.nbody != 3 or mj_model.njnt != 2 or mj_model.nu != 2:
        raise ValueError(
            "env.backend='jax': expected a two-link arm (2 bodies, 2 hinges, 2 motors)"
        )
    ok = (
        np.allclose(mj_model.body_iquat[1:], [1, 0, 0, 0])
        and np.allclose(mj_model.jnt_axis, [0, -1, 0])
        and np.allclose(mj_model.body_ipos[1:, :2], 0)
        and np.allclose(mj_model.dof_damping, 0)
        and np.allclose(mj_model.dof_armature, 0)
        and np.allclose(mj_model.opt.gravity[:2], 0)
        and mj_model.opt.integrator == 0
    )
    if not ok:
        raise ValueError("env.backend='jax': the MJCF is not the planar arm the fast path models")
    f = lambda a: jnp.asarray(np.asarray(a, np.float64), dtype)  # noqa: E731
    return FastParams(
        m=f(mj_model.body_mass[1:]),
        c=f(-mj_model.body_ipos[1:, 2]),
        I=f(mj_model.body_inertia[1:, 1]),
        l1=f(-mj_model.body_pos[2, 2]),
        gravity=f(-mj_model.opt.gravity[2]),
        timestep=f(mj_model.opt.timestep),
    )


def acceleration(p: FastParams, q, dq, tau):
    """ddq (2,) of the arm at angles q (2,), velocities dq (2,), joint torques tau (2,)."""
    m1, m2 = p.m[0], p.m[1]
    c1, c2 = p.c[0], p.c[1]
    cos2, sin2 = jnp.cos(q[1]), jnp.sin(q[1])
    M11 = p.I[0] + p.I[1] + m1 * c1**2 + m2 * (p.l1**2 + c2**2 + 2 * p.l1 * c2 * cos2)
    M12 = p.I[1] + m2 * (c2**2 + p.l1 * c2 * cos2)
    M22 = p.I[1] + m2 * c2**2
    h = m2 * p.l1 * c2 * sin2
    bias = jnp.stack([-h * (2 * dq[0] * dq[1] + dq[1] ** 2), h * dq[0] ** 2])
    s1, s12 = jnp.sin(q[0]), jnp.sin(q[0] + q[1])
    grav = p.gravity * jnp.stack([m1 * c1 * s1 + m2 * (p.l1 * s1 + c2 * s12), m2 * c2 * s12])
    rhs = tau - bias - grav
    det = M11 * M22 - M12**2
    return jnp.stack([M22 * rhs[0] - M12 * rhs[1], M11 * rhs[1] - M12 * rhs[0]]) / det


def step(p: FastParams, x, u):
    """One semi-implicit Euler step of (q, dq) with torques u (2,)."""
    q, dq = x
    dq = dq + p.timestep * acceleration(p, q, dq, u)
    return (q + p.timestep * dq, dq)
