"""The car's pose read off its simulator state (shared by the task and its bicycle model)."""

from __future__ import annotations

import jax.numpy as jnp

__all__ = ["car_pose", "frame", "wrap", "yaw_of"]


def wrap(a):
    """Angle wrapped to (-pi, pi]."""
    return jnp.arctan2(jnp.sin(a), jnp.cos(a))


def yaw_of(quat):
    """Heading (rotation about z) of a unit quaternion (w, x, y, z)."""
    w, x, y, z = quat
    return jnp.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def frame(psi):
    """(T, N): unit heading and left normal for heading psi."""
    c, s = jnp.cos(psi), jnp.sin(psi)
    return jnp.stack([c, s]), jnp.stack([-s, c])


def car_pose(x):
    """(p (2,), psi (), v (2,), w ()) of a simulator state: position and heading of the chassis,
    its world-frame velocity and yaw rate."""
    qpos, qvel = x[0], x[1]
    quat = qpos[3:7]
    w, qx, qy, qz = quat
    # Free-joint angular velocity is in the body frame; the world z component is R[2] . omega.
    r2 = jnp.stack([2 * (qx * qz - w * qy), 2 * (qy * qz + w * qx), 1 - 2 * (qx * qx + qy * qy)])
    return qpos[:2], yaw_of(quat), qvel[:2], r2 @ qvel[3:6]
