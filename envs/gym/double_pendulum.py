"""Gymnasium's InvertedDoublePendulum-v5 as an episodic task on its MJX twin
(``task = "gym_inverted_double_pendulum"``).

The model is Gymnasium's own ``inverted_double_pendulum.xml`` (a cart on a rail, slider range
+-1 m, gear 500, ctrlrange [-1, 1]; two 0.6 m poles on hinges about +y; RK4 at 10 ms),
frame_skip 5 (a control step is 50 ms), episodes of 1000 steps, Gymnasium's reset
(``inverted_double_pendulum_v5``): qpos = qpos0 + U(-0.1, 0.1) and qvel = qvel0 + 0.1 N(0, 1)
on every joint, and its termination: the second pole's tip at a height y <= 1 m (upright it is
at 1.2 m; or a non-finite state), after which the reward stops. Gymnasium's reward, 10 per step
alive - (0.01 x_tip^2 + (y_tip - 2)^2) - (1e-3 dangle1^2 + 5e-3 dangle2^2), is at most 9.36 a
step upright: a threshold of 9100 over 1000 steps asks that no episode falls. The learner's
cost is a quadratic surrogate on the state, the pendulum's (:mod:`envs.gym.pendulum`):

    state s  = (x, angle1, angle2, dx, dangle1, dangle2) = (qpos, qvel)  n = 6, reference 0
               angle2 is the second pole's angle relative to the first (its hinge)
    features = s                                                       k = 6, m = 1
    cost     = 1/2 s^T diag(Q) s + 1/2 R u^2, by default Q = (1, 25, 25, 1, 1, 1) (1/2 at the
               rail's end, at 0.2 rad, at 1 m/s and 1 rad/s, as the pendulum's), R = 0
    H        = 5 control steps (0.25 s)
    S        = [[1], [-1], [1], [-1], [1], [1]]
    termination: the tip at y <= 1 at s_{t+1}, as Gymnasium (y = l0 + l1 cos a1 + l2 cos(a1 +
               a2), :func:`tip`); the steps after it in its window are masked and logged at
               ``dead_cost`` each

Why this S and this H. As for the pendulum, S stands for the window sum of the closed-loop
Jacobians d s_t'/d u_t under a balancing policy. ``tests/test_gym_tasks.py`` measures them in
MuJoCo C under LQR gains of the task's own cost (R = 0.1, 10, 1000: the gains differ, the signs
below do not). One push of +u (gear +500 on the slider) moves the cart forward and bends the
poles back: signs (+, -, +, +, -, +) on (x, a1, a2, dx, da1, da2). Under the closed loop the
sums do not settle as the window grows, unlike the pendulum's: the loop rings (complex poles)
and every row's sign changes with H: (+, -, +, -, +, +) over 5 steps, (-, +, +, -, +, -) over 8
to 10, (-, +, -, +, +, -) over 20, (+, +, -, +, ., .) over 25 to 30 (the rates' rows about zero,
their signs changing with the gain), and past 50 steps the cart's drift outweighs every other
row. No H gives signs that hold over the windows around it, so H is chosen by what the signs
do on the way to a balancing gain: H = 5 is the longest window whose closed-loop signs agree
with the exact gradient along it. On the linearisation, for theta = c theta_LQR, c = 0 to 1
(the first window from a reset), the cosine between PGSD's expected step with this S and the
exact gradient's is at least 0.99, where the 25-step window's signs give -0.94 at c = 0.6 and
agree only near c = 1. In the learner (sgd, 3 seeds, 20000 steps) from 0.6 theta_LQR (7539 in
50 Gymnasium episodes), the 25-step signs at H = 25 dropped it to 74 at alpha 1e-5; this S at
H = 5 kept it (8758).

What limits learning (docs/tasks/gym.md has the records). theta = 0 falls within about 10
steps (Gymnasium return 87), and no setting tried learned to balance from there (3 seeds
each: PGSD with the one push's signs and the closed-loop signs over 5 and 25 steps, H = 5, 10,
25, sgd at alpha 1e-3 to 0.1 and Adam at 1e-3 to 3e-2, up to 100000 steps; the exact gradient at
H = 5, 10, 25, sgd 1e-4 to 1 and Adam; the best mean return 349, the exact gradient with Adam):
the gains grow along the falling mode until the control saturates. With one control every
estimate is sum_t phi_t g_t, in the span of the visited states, and from theta = 0 those are
the two unstable modes of the fall (eigenvalues 1.56 and 1.23 a step), whose span holds no
stabilising gain (on the linearisation the least spectral radius there is 1.10). And a falling
window's states grow by 1.56 a step and its gradient with their square, so a step size that
survives the falls barely moves a balancing gain: from 0.6 theta_LQR (sgd, H = 5) alpha 1e-5
left it where it was and 3e-5 made it fall (105). Hence ``theta0`` = 0.7 theta_LQR in
configs/gym_inverted_double_pendulum_v5.toml: the weakest start along the LQR gain from which
a short trial reached the threshold (3 seeds at alpha 1e-5, the gains then rounded to 3
decimals: 9208, where the start alone scored 8994 in 50 episodes; from 0.6 theta_LQR learning
did not lift it). docs/tasks/gym.md has the 10-seed scores from this start and from theta = 0.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import ClassVar, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pgsd_jax._checks import float_dtype
from pgsd_jax.core.problem import Problem, Task
from pgsd_jax.envs.gym import common
from pgsd_jax.envs.gym.score import benchmark_scores

S = np.array([[1.0], [-1.0], [1.0], [-1.0], [1.0], [1.0]], np.float32)  # see the module docstring
HEIGHT = 1.0  # Gymnasium's tip height (m) at or below which an episode terminates

__all__ = ["Config", "S", "benchmark_scores", "build", "make_task", "tip"]


@dataclasses.dataclass(frozen=True)
class Config(common.BalanceConfig):
    """The [env] table of ``task = "gym_inverted_double_pendulum"`` (and
    :class:`common.BalanceConfig`'s fields)."""

    DEFAULT_ID: ClassVar[str] = "InvertedDoublePendulum-v5"
    DEFAULT_XML: ClassVar[str] = "gymnasium:envs/mujoco/assets/inverted_double_pendulum.xml"
    STATE: ClassVar[tuple[str, ...]] = ("x", "angle1", "angle2", "dx", "dangle1", "dangle2")

    frame_skip: int = 5
    """MuJoCo steps per control step (Gymnasium's 5: a control step is 50 ms)."""
    episode_length: int = 1000
    """Control steps per episode (Gymnasium's 1000)."""
    H: int = 5
    """Horizon: control steps per update (0.25 s: the longest window whose closed-loop sign
    agrees with the exact gradient on the way to a balancing gain, the module docstring)."""
    Q: tuple[float, ...] = (1.0, 25.0, 25.0, 1.0, 1.0, 1.0)
    """Diagonal of the state cost's weights (x, angle1, angle2, dx, dangle1, dangle2)."""
    reset_noise: float = 0.1
    """Reset: qpos = qpos0 + U(-reset_noise, reset_noise), qvel = qvel0 + reset_noise N(0, 1)
    on every joint (Gymnasium's reset_noise_scale 0.1)."""

    def __post_init__(self):
        super().__post_init__()
        if not 0 <= self.reset_noise < 0.3:
            raise ValueError(
                "env.reset_noise: expected 0 <= noise < 0.3 (a reset must start alive: at 0.3 the"
                f" worst one's tip is at 1.07 m, above {HEIGHT}), got {self.reset_noise}"
            )


class Params(NamedTuple):
    """model/data0: MJX model and blank data; qpos0 (3,); reset_noise (); links (3,): the
    hinge's height above the slider, the first and the second pole's lengths to the tip."""

    model: object
    data0: object
    qpos0: jax.Array
    reset_noise: jax.Array
    links: jax.Array


def tip(links, s):
    """(2,) the second pole's tip (x, height) of s (6,) (hinges about +y: an angle a turns a
    pole's top towards +x, so x = x_cart + l1 sin a1 + l2 sin(a1 + a2))."""
    a1, a12 = s[1], s[1] + s[2]
    x = s[0] + links[1] * jnp.sin(a1) + links[2] * jnp.sin(a12)
    return jnp.stack([x, links[0] + links[1] * jnp.cos(a1) + links[2] * jnp.cos(a12)])


def terminated(params: Params, s: jax.Array) -> jax.Array:
    """() bool: Gymnasium's termination, the tip at or below 1 m, or a non-finite state; s (6,)."""
    return (tip(params.links, s)[1] <= HEIGHT) | ~jnp.all(jnp.isfinite(s))


def reset(params, key):
    """x = (qpos (3,), qvel (3,)) drawn as Gymnasium's reset draws it (module docstring)."""
    k_q, k_v = jax.random.split(key)
    a = params.reset_noise
    qpos = params.qpos0 + jax.random.uniform(k_q, (3,), minval=-a, maxval=a)
    return qpos, a * jax.random.normal(k_v, (3,))


@functools.cache
def make_task(step, length: int, dead_cost: float) -> Task:
    """The double pendulum Task over x = (qpos (3,), qvel (3,)) with the physics ``step``."""
    return common.balance_task(
        "gym_inverted_double_pendulum", 6, reset, terminated, step, length, dead_cost
    )


def links(mj_model) -> np.ndarray:
    """(3,) Params.links read off the model: the hinge's height, the poles' lengths."""
    hinge = mj_model.body("cart").pos[2] + mj_model.body("pole").pos[2]
    return np.array([hinge, mj_model.body("pole2").pos[2], mj_model.site("tip").pos[2]])


def build(cfg: Config) -> Problem:
    """The double pendulum Problem (module docstring)."""
    mj_model, model, data0 = common.load(cfg)
    common.check_model(mj_model, "InvertedDoublePendulum", nq=3, nv=3, nu=1)
    f = float_dtype()
    params = Params(
        model,
        data0,
        jnp.asarray(mj_model.qpos0, f),
        jnp.asarray(cfg.reset_noise, f),
        jnp.asarray(links(mj_model), f),
    )
    step, jacobians = common.physics(cfg, mj_model)
    task = make_task(step, cfg.episode_length, float(cfg.dead_cost))
    return common.balance_problem(cfg, task._replace(jacobians=jacobians), params, S)
