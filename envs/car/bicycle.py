"""A kinematic bicycle model of the RC car, on the car's own simulator state: the "deliberately
simple" model for the ``model`` estimator (``[method.model] kind = "bicycle"``).

With the chassis at position p, heading psi, forward speed v (the world velocity along the
heading) and the controls u = (throttle, steering angle), one control step of dt:

    delta = k_s u_steer                          front wheel angle (the servo taken as instant)
    v'    = v + dt / tau (v_top u_throttle - v)   forward speed: a first-order lag
    w'    = v' tan(delta) / L                     yaw rate of a bicycle without slip
    psi'  = psi + dt v tan(delta) / L,   p' = p + dt v (cos psi, sin psi)

Constants read off car.xml (:data:`CONSTANTS`): wheelbase L = 0.26 m; v_top = 4 m/s, the
motor's no-load wheel speed (89 rad/s) times the wheel radius (0.045 m); tau = v_top / a_0 =
0.79 s with a_0 = 5.0 m/s^2 the standstill acceleration at full throttle (0.34 N m on the axle
over the wheel radius, over the car's 1.5 kg); steering gain k_s = 1.

Mapped back to the simulator state x = (qpos (13,), qvel (12,)): position and a yaw-only
orientation, the world velocity v' (cos psi', sin psi') and the yaw rate w' (body z); the height,
the vertical velocity and the wheel and steering joints are carried over unchanged (the model
says nothing of them: identity rows in its Jacobian), roll and pitch are dropped.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from pgsd_jax.envs.car.pose import car_pose


class Constants(NamedTuple):
    wheelbase: float = 0.26
    v_top: float = 4.0
    tau: float = 0.79
    steer_gain: float = 1.0


CONSTANTS = Constants()


def step(x, u, dt, c: Constants = CONSTANTS):
    """One control step of the bicycle from simulator state x; u = (throttle, steering)."""
    qpos, qvel = x
    p, psi, v_world, _ = car_pose(x)
    heading = jnp.stack([jnp.cos(psi), jnp.sin(psi)])
    v = v_world @ heading
    turn = jnp.tan(c.steer_gain * u[1]) / c.wheelbase
    v_next = v + dt / c.tau * (c.v_top * u[0] - v)
    psi_next = psi + dt * v * turn
    p_next = p + dt * v * heading
    quat = jnp.stack([jnp.cos(psi_next / 2), 0.0 * psi_next, 0.0 * psi_next, jnp.sin(psi_next / 2)])
    qpos = qpos.at[:2].set(p_next).at[3:7].set(quat)
    vel = v_next * jnp.stack([jnp.cos(psi_next), jnp.sin(psi_next)])
    qvel = qvel.at[:2].set(vel).at[3:5].set(0.0).at[5].set(v_next * turn)
    return (qpos, qvel)
