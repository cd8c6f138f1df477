"""Gymnasium's InvertedPendulum-v5 as an episodic task on its MJX twin
(``task = "gym_inverted_pendulum"``).

The model is Gymnasium's own ``inverted_pendulum.xml`` (a cart on a rail, slider range
+-1 m, gear 100, ctrlrange [-3, 3]; a pole on a hinge; RK4 at 20 ms), frame_skip 2 (a control
step is 40 ms), episodes of 1000 steps, Gymnasium's reset (``inverted_pendulum_v5``): qpos and
qvel each qpos0 + U(-0.01, 0.01), and its termination: |angle| > 0.2 rad (or a non-finite
state), after which the reward stops. Gymnasium's reward is +1 per step survived: it has no
useful gradient, so the learner's cost is a surrogate on the state:

    state s  = (x, angle, dx, dangle) = (qpos, qvel)                   n = 4, reference 0
    features = s                                                       k = 4, m = 1, theta0 = 0
    cost     = 1/2 (Qx x^2 + Qa angle^2 + Qdx dx^2 + Qda dangle^2) + 1/2 R u^2, by default
               Qa = 1 / 0.2^2 (1/2 at the termination angle), Qx = 1 (1/2 at the rail's end),
               Qdx = Qda = 1 (1/2 at 1 m/s and 1 rad/s), R = 0
    H        = 25 control steps (1 s)
    S        = [[-1], [-1], [-1], [-1]]
    termination: |angle| > 0.2 at s_{t+1}, as Gymnasium; the steps after it in its window
               are masked (pgsd_jax.learning.learn) and logged at ``dead_cost`` each

Why this S and this H. S stands for the Jacobians d s_t'/d u_t of Algorithm 1, which hold the
policy's response at the steps between t and t' (the closed loop: the exact gradient,
:mod:`pgsd_jax.estimators.exact`, uses the same ones); what enters an update is their sum over
the window. For the pole the sign is the one of a single push: a positive force (gear +100 on
the slider) accelerates the cart towards +x and so turns the pole back (the hinge's axis is +y:
a positive angle leans the pole's top towards +x), angle and rate alike. For the cart the one
push says +1 (the cart moves forward), but that is not the sign over the time that balancing
takes: a policy that keeps the pole up answers the pole tipped back by driving the cart
backwards to get under it, so within a few tenths of a second of the push the cart is behind
where it would have been, and over a 1 s window the summed effect on the cart's position and
velocity is negative. This is the non-minimum-phase cart-pole: an LQR gain on x has the sign
"push further away" (theta_x > 0 in u = theta^T s), and a PGSD step with S_x = +1 moves
theta_x the other way, the myopic one: that gives the closed loop a slow unstable mode (the
cart and pole drifting off together), so the pole falls after a few hundred steps.
``tests/test_gym_tasks.py`` measures these signs in MuJoCo C under LQR gains of the task's own
cost (window sums of central differences of a pushed rollout): over H = 25 the cart's rows and
the angle's are negative, the pole's rate about zero (negative, or a fraction of a percent of
the other rows: after the push's first step the loop rings, so the rate's row keeps the one
push's sign), while over 10 steps (0.4 s) the cart's position row is still positive. H = 25 is
long enough for the cart's sign to settle, and the exact gradient needs the longer window as
well: over 10 steps its best gain for the cart is the myopic one too. The rates' weights Qdx,
Qda give the velocity gains their own signal: without them (H = 10, the old default) PGSD's
rate gain on the pole grew with nothing to hold it until the closed loop rang and diverged, and
(H = 25) the velocity gains stay small and the slow mode stays on more seeds. docs/tasks/gym.md
has the scores and how they were measured.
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

S = np.array([[-1.0], [-1.0], [-1.0], [-1.0]], np.float32)  # see the module docstring
LIMIT = 0.2  # Gymnasium's |angle| beyond which an episode terminates

__all__ = ["Config", "S", "benchmark_scores", "build", "make_task"]


@dataclasses.dataclass(frozen=True)
class Config(common.BalanceConfig):
    """The [env] table of ``task = "gym_inverted_pendulum"`` (and :class:`common.BalanceConfig`'s
    fields)."""

    DEFAULT_ID: ClassVar[str] = "InvertedPendulum-v5"
    DEFAULT_XML: ClassVar[str] = "gymnasium:envs/mujoco/assets/inverted_pendulum.xml"
    STATE: ClassVar[tuple[str, ...]] = ("x", "angle", "dx", "dangle")

    episode_length: int = 1000
    """Control steps per episode (Gymnasium's 1000)."""
    H: int = 25
    """Horizon: control steps per update (1 s: the time over which a push's effect on the cart
    has the sign of S, the module docstring)."""
    Q: tuple[float, ...] = (1.0, 1 / LIMIT**2, 1.0, 1.0)
    """Diagonal of the state cost's weights (x, angle, dx, dangle)."""
    reset_noise: float = 0.01
    """Reset: qpos and qvel each qpos0 + U(-reset_noise, reset_noise) (Gymnasium's 0.01)."""

    def __post_init__(self):
        super().__post_init__()
        if not 0 <= self.reset_noise < LIMIT:
            raise ValueError(
                f"env.reset_noise: expected 0 <= noise < {LIMIT} (the termination angle: a reset"
                f" must start alive), got {self.reset_noise}"
            )


class Params(NamedTuple):
    """model/data0: MJX model and blank data; qpos0 (2,); reset_noise ()."""

    model: object
    data0: object
    qpos0: jax.Array
    reset_noise: jax.Array


def terminated(params: Params, s: jax.Array) -> jax.Array:
    """() bool: Gymnasium's termination, |angle| > 0.2 or a non-finite state; s (4,)."""
    return (jnp.abs(s[1]) > LIMIT) | ~jnp.all(jnp.isfinite(s))


def reset(params, key):
    """x = (qpos (2,), qvel (2,)) drawn as Gymnasium's reset draws it (module docstring)."""
    k_q, k_v = jax.random.split(key)
    a = params.reset_noise
    qpos = params.qpos0 + jax.random.uniform(k_q, (2,), minval=-a, maxval=a)
    return qpos, jax.random.uniform(k_v, (2,), minval=-a, maxval=a)


@functools.cache
def make_task(step, length: int, dead_cost: float) -> Task:
    """The pendulum Task over x = (qpos (2,), qvel (2,)) with the physics ``step``."""
    return common.balance_task(
        "gym_inverted_pendulum", 4, reset, terminated, step, length, dead_cost
    )


def build(cfg: Config) -> Problem:
    """The pendulum Problem (module docstring)."""
    mj_model, model, data0 = common.load(cfg)
    common.check_model(mj_model, "InvertedPendulum", nq=2, nv=2, nu=1)
    f = float_dtype()
    params = Params(model, data0, jnp.asarray(mj_model.qpos0, f), jnp.asarray(cfg.reset_noise, f))
    step, jacobians = common.physics(cfg, mj_model)
    task = make_task(step, cfg.episode_length, float(cfg.dead_cost))
    return common.balance_problem(cfg, task._replace(jacobians=jacobians), params, S)
