"""Gymnasium's Reacher-v5 as an episodic task on its MJX twin (``task = "gym_reacher"``).

The model is Gymnasium's own ``reacher.xml`` (a planar two-joint arm, gear 200, ctrlrange
[-1, 1], RK4 at 10 ms), frame_skip 2 (a control step is 20 ms), episodes of 50 steps, and
Gymnasium's reset (``reacher_v5.reset_model``): qpos = qpos0 + U(-0.1, 0.1) on every joint,
the target's two slide joints then set to a goal uniform in the disc of radius 0.2 (Gymnasium
draws it by rejection from the square, the same distribution), qvel = U(-0.005, 0.005) on the
arm, 0 on the target. No termination. With l1 = 0.1, l2 = 0.11 the links (read off the model):

    q* = the target's inverse kinematics, elbow on the side of q2 (sign q2, + at 0):
         q2* = sign(q2) acos((|p|^2 - l1^2 - l2^2) / (2 l1 l2)),
         q1* = atan2(p_y, p_x) - atan2(l2 sin q2*, l1 + l2 cos q2*)      (no gradient: p is fixed)
    state s  = (wrap(q1 - q1*), q2 - q2*, dq1, dq2, q1*, q2*)       n = 6, reference 0
    features = (e1, e2, v dq1, v dq2), v = ``velocity_scale``        k = 4, m = 2, theta0 = 0
    cost     = w_d (sqrt(|f(q) - f(q*)|^2 + eps^2) - eps) + 1/2 Qv |dq|^2 + w_u |u|^2
               f the fingertip's planar kinematics: Gymnasium's reward -|fingertip - target|
               - |a|^2 with its weights w_d = w_u = 1 (f(q*) = p wherever p is reachable,
               |p| >= l2 - l1), smoothed at eps = 1 mm; Qv = 0 by default
    S        = [[1, 0], [0, 1], [1, 0], [0, 1], [0, 0], [0, 0]]: each torque (gear +200)
               turns its own joint forward, angle and velocity (the paper's rule for its arm);
               the target's rows are 0 (no control moves it)

The one-step cost of step t is c_state(s_{t+1}) + c_control(u_t), so an episode's surrogate
cost is Gymnasium's return with its sign changed, up to the smoothing and the clip of the
action (the learner's u is clipped to ctrlrange in the physics; its cost is on u itself).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import ClassVar, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pgsd_jax._checks import check_positive, float_dtype
from pgsd_jax.core.costs import Cost
from pgsd_jax.core.problem import Episode, Problem, Task, make_problem
from pgsd_jax.envs.gym import common
from pgsd_jax.envs.gym.score import benchmark_scores

S = np.array([[1, 0], [0, 1], [1, 0], [0, 1], [0, 0], [0, 0]], np.float32)
EPS = 1e-3

__all__ = ["Config", "S", "benchmark_scores", "build", "make_task"]


@dataclasses.dataclass(frozen=True)
class Config(common.Config):
    """The [env] table of ``task = "gym_reacher"`` (and :class:`common.Config`'s fields)."""

    DEFAULT_ID: ClassVar[str] = "Reacher-v5"
    DEFAULT_XML: ClassVar[str] = "gymnasium:envs/mujoco/assets/reacher.xml"

    episode_length: int = 50
    """Control steps per episode (Gymnasium's 50)."""
    qpos_noise: float = 0.1
    """Reset: each joint's qpos is qpos0 + U(-qpos_noise, qpos_noise) (Gymnasium's 0.1)."""
    qvel_noise: float = 0.005
    """Reset: each arm joint's qvel is U(-qvel_noise, qvel_noise) (Gymnasium's 0.005)."""
    goal_radius: float = 0.2
    """Reset: the target is uniform in the disc of this radius (Gymnasium's 0.2 m)."""
    w_dist: float = 1.0
    """Weight of the fingertip-to-target distance (Gymnasium's reward_dist_weight)."""
    w_ctrl: float = 1.0
    """Weight of |u|^2 (Gymnasium's reward_control_weight)."""
    Qv: float = 0.0
    """Weight of 1/2 |dq|^2 (the joint velocities; not in Gymnasium's reward)."""
    velocity_scale: float = 0.1
    """v: the velocity features are v dq (s per rad)."""

    def __post_init__(self):
        super().__post_init__()
        for name in ("qpos_noise", "qvel_noise", "w_dist", "w_ctrl", "Qv"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"env.{name}: expected >= 0, got {getattr(self, name)}")
        check_positive("env.goal_radius", self.goal_radius)
        check_positive("env.velocity_scale", self.velocity_scale)


class Params(NamedTuple):
    """model/data0: MJX model and blank data; qpos0 (4,), links (2,) l1, l2; target (2,) the
    target body's position at qpos0 (slide joints add qpos - qpos0 to it); qpos_noise,
    qvel_noise, goal_radius: the reset's (); v: the velocity features' scale ()."""

    model: object
    data0: object
    qpos0: jax.Array
    links: jax.Array
    target: jax.Array
    qpos_noise: jax.Array
    qvel_noise: jax.Array
    goal_radius: jax.Array
    v: jax.Array


def fingertip(links, q):
    """(2,) planar fingertip position of joint angles q (2,)."""
    l1, l2 = links[0], links[1]
    return jnp.stack(
        [
            l1 * jnp.cos(q[0]) + l2 * jnp.cos(q[0] + q[1]),
            l1 * jnp.sin(q[0]) + l2 * jnp.sin(q[0] + q[1]),
        ]
    )


def inverse_kinematics(links, p, q2):
    """(2,) q*: the joint angles that put the fingertip at p (2,), elbow on q2's side."""
    l1, l2 = links[0], links[1]
    c2 = (p @ p - l1**2 - l2**2) / (2 * l1 * l2)
    q2s = jnp.where(q2 < 0, -1.0, 1.0) * jnp.arccos(jnp.clip(c2, -1 + 1e-6, 1 - 1e-6))
    q1s = jnp.arctan2(p[1], p[0]) - jnp.arctan2(l2 * jnp.sin(q2s), l1 + l2 * jnp.cos(q2s))
    return jnp.stack([q1s, q2s])


def wrap(a):
    """Angles to [-pi, pi)."""
    return (a + jnp.pi) % (2 * jnp.pi) - jnp.pi


@functools.cache
def make_task(step, length: int) -> Task:
    """The Reacher Task over x = (qpos (4,), qvel (4,)) with the physics ``step``."""

    def init(params, key):
        k_q, k_r, k_a, k_v = jax.random.split(key, 4)
        a = params.qpos_noise
        qpos = params.qpos0 + jax.random.uniform(k_q, (4,), minval=-a, maxval=a)
        r = params.goal_radius * jnp.sqrt(jax.random.uniform(k_r))
        angle = 2 * jnp.pi * jax.random.uniform(k_a)
        goal = r * jnp.stack([jnp.cos(angle), jnp.sin(angle)])
        qpos = qpos.at[2:].set(goal)
        b = params.qvel_noise
        qvel = jnp.zeros(4).at[:2].set(jax.random.uniform(k_v, (2,), minval=-b, maxval=b))
        return qpos, qvel

    def observe(params, x, t):
        qpos, qvel = x
        p = jax.lax.stop_gradient(params.target + qpos[2:] - params.qpos0[2:])
        q_star = jax.lax.stop_gradient(inverse_kinematics(params.links, p, qpos[1]))
        e = jnp.stack([wrap(qpos[0] - q_star[0]), qpos[1] - q_star[1]])
        return jnp.concatenate([e, qvel[:2], q_star])

    def reference(params, t):
        return jnp.zeros(6, params.qpos0.dtype)

    def features(params, s, t):
        return jnp.concatenate([s[:2], params.v * s[2:4]])

    def position(params, s, t):
        return fingertip(params.links, s[4:6] + s[:2])

    task = Task("gym_reacher", 6, 2, 4, init, step, observe, reference, features, position)
    return task._replace(episode=Episode(length))


@functools.cache
def reacher_cost() -> Cost:
    """The surrogate (module docstring). cost_params {"w_dist", "w_ctrl", "Qv": (), "links":
    (2,)}; e = s (reference 0)."""

    def state(cp, t, e):
        q_star = e[4:6]
        d = fingertip(cp["links"], q_star + e[:2]) - fingertip(cp["links"], q_star)
        dist = jnp.sqrt(d @ d + EPS**2) - EPS
        return cp["w_dist"] * dist + 0.5 * cp["Qv"] * (e[2:4] @ e[2:4])

    def control(cp, t, u, u_prev):
        return cp["w_ctrl"] * (u @ u)

    def check(cp, n, m):
        for key in ("w_dist", "w_ctrl", "Qv"):
            if jnp.shape(cp[key]) != () or float(cp[key]) < 0:
                raise ValueError(f"{key}: expected a number >= 0, got {cp[key]!r}")

    return Cost(state, control, check)


def build(cfg: Config) -> Problem:
    """The Reacher Problem (module docstring); its reset checked against the model's target
    joints (ValueError ``env.goal_radius`` for a goal outside their range or the arm's reach)."""
    mj_model, model, data0 = common.load(cfg)
    common.check_model(mj_model, "Reacher", nq=4, nv=4, nu=2)
    links = np.array([mj_model.body("body1").pos[0], mj_model.body("fingertip").pos[0]])
    reach = float(links.sum())
    slide_range = np.abs(mj_model.jnt_range[2:4]).min()  # the goal is set as their qpos
    if cfg.goal_radius >= min(reach, slide_range):
        raise ValueError(
            f"env.goal_radius: the goal must fit the target's slide joints (+-{slide_range:.3g} m)"
            f" and the arm's reach ({reach:.3g} m), got {cfg.goal_radius}"
        )
    f = float_dtype()
    params = Params(
        model,
        data0,
        jnp.asarray(mj_model.qpos0, f),
        jnp.asarray(links, f),
        jnp.asarray(mj_model.body("target").pos[:2], f),
        *(jnp.asarray(v, f) for v in (cfg.qpos_noise, cfg.qvel_noise, cfg.goal_radius)),
        jnp.asarray(cfg.velocity_scale, f),
    )
    step, jacobians = common.physics(cfg, mj_model)
    cp = {
        "w_dist": jnp.asarray(cfg.w_dist, f),
        "w_ctrl": jnp.asarray(cfg.w_ctrl, f),
        "Qv": jnp.asarray(cfg.Qv, f),
        "links": jnp.asarray(links, f),
    }
    return make_problem(
        make_task(step, cfg.episode_length)._replace(jacobians=jacobians),
        reacher_cost(),
        H=cfg.H,
        params=params,
        cost_params=cp,
        S=S,
        noise_std=cfg.noise_std,
        diverge_cost=1e3,
    )
