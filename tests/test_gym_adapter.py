"""The Gymnasium loop on Pendulum-v1 (pure Python): updates every H steps, evaluation leaves theta
alone, and the reported cost and return are those of the episode, checked by hand."""

from __future__ import annotations

import numpy as np
import optax
import pytest

gym = pytest.importorskip("gymnasium")  # the [peers] extra (installed by [dev])

from pgsd_jax.interop.asktell import AskTell  # noqa: E402
from pgsd_jax.interop.gym_adapter import GymLoop  # noqa: E402
from pgsd_jax.interop.trace_api import TraceUpdater  # noqa: E402


def state(obs):
    return np.array([np.arctan2(obs[1], obs[0]), obs[2]])


def features(s, t):
    return s


@pytest.fixture(scope="module")
def loop():
    env = gym.make("Pendulum-v1")
    updater = TraceUpdater([[1.0], [1.0]], optax.sgd(0.01), Q=[1.0, 0.1], R=[0.002])
    return GymLoop(env, AskTell(updater, [[-1.0], [-0.2]], features, H=5), state)


class NearUpright(gym.Wrapper):
    """Pendulum-v1 started within 0.3 rad (and 0.3 rad/s) of upright, where a torque of at most
    2 can hold it: the task the signed derivative can learn from a few episodes. (From
    Pendulum's default starts, anywhere on the circle, the clipped torque cannot swing it up;
    there PGSD raises the gains into saturation and the cost grows: 677 -> 3535 over 10
    episodes at alpha 0.01, measured here.)"""

    def reset(self, *, seed=None, options=None):
        return self.env.reset(seed=seed, options={"x_init": 0.3, "y_init": 0.3})


def test_learning_episode_updates_every_H_steps(loop):
    loop.agent.restart()
    ep = loop.episode(seed=0, learn=True)
    assert ep.steps == 200 and ep.updates == 40 and loop.agent.updates == 40


def test_learning_lowers_the_cost_of_the_same_evaluation_episodes():
    """theta0 (u = -angle - 0.2 velocity) is too weak to hold the pendulum up (gravity gives
    15 sin(angle) of angular acceleration, the torque 3 u); two training episodes of PGSD, then
    the same five held-out episodes (env seeds 100..104) scored before and after: every one's
    PGSD cost falls (measured 544-565 -> 0.2-0.5) and its return rises (-1100 -> -0.7 on
    average)."""
    updater = TraceUpdater([[1.0], [1.0]], optax.sgd(0.01), Q=[1.0, 0.1], R=[0.002])
    loop = GymLoop(
        NearUpright(gym.make("Pendulum-v1")),
        AskTell(updater, [[-1.0], [-0.2]], features, H=5),
        state,
    )
    held_out = np.arange(100, 105)
    before = loop.run(held_out, learn=False)
    train = loop.run([0, 1], learn=True)
    after = loop.run(held_out, learn=False)
    assert [e.updates for e in train] == [40, 40]
    for b, a in zip(before, after, strict=True):
        assert a.cost < 0.01 * b.cost and a.ret > b.ret, (b, a)
    assert np.mean([e.ret for e in after]) > -10.0  # upright and still: the return's best is 0


def test_evaluation_leaves_theta_alone_and_reports_the_episode(loop):
    loop.agent.restart()
    theta = np.asarray(loop.agent.theta, np.float64)
    ep = loop.episode(seed=3, learn=False)
    np.testing.assert_array_equal(loop.agent.theta, theta)
    # By hand: the same policy on a fresh env with the same seed.
    env = gym.make("Pendulum-v1")
    obs, _ = env.reset(seed=3)
    s, cost, ret = state(obs), 0.0, 0.0
    for _ in range(200):
        u = s @ theta
        obs, r, *_ = env.step(np.clip(u, -2, 2).astype(np.float32))
        s = state(obs)
        cost += 0.5 * (s[0] ** 2 + 0.1 * s[1] ** 2) + 0.5 * 0.002 * u[0] ** 2
        ret += r
    np.testing.assert_allclose(ep.cost, cost, rtol=1e-5)
    np.testing.assert_allclose(ep.ret, ret, rtol=1e-6)
    assert ep.updates == 0
