"""PGSD on a Gymnasium environment through the ask/tell loop, with a user-given S and feature map.

Gymnasium gives observations and rewards; PGSD needs a state s whose deviation the cost
penalises, a feature map phi(s, t) and the signs S of d s / d u. The user supplies:

    state(obs) -> s (n,)          what the cost and S are about (deviations, angles, ...)
    features(s, t) -> phi (k,)    the linear policy's inputs, u = theta^T phi
    action(u) -> a                what is sent to env.step (default: clipped to the action box)

and the usual TraceUpdater settings (S, Q, R, optimiser). Each episode: reset, then act/observe
every step until terminated or truncated; a partial window at the end of an episode is dropped
(choose H dividing the episode length to use every step). The environment's own reward is
recorded next to the PGSD cost, so both can be reported.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from pgsd_jax.core import costs as costs_lib
from pgsd_jax.interop.asktell import AskTell


class Episode(NamedTuple):
    """One episode: cost () PGSD cost sum_t c_state(s_{t+1}) + c_control(u_t); ret () the
    environment's return; steps () int; updates () int (PGSD updates made during it)."""

    cost: float
    ret: float
    steps: int
    updates: int


class GymLoop:
    """A Gymnasium env driven by an :class:`~pgsd_jax.interop.asktell.AskTell` agent.

    env: a gymnasium.Env with a Box action space; agent: the AskTell (its features, S, cost);
    state: obs -> s; action: u -> env action (default: clip u to the action space)."""

    def __init__(self, env, agent: AskTell, state: Callable, action: Callable | None = None):
        self.env, self.agent, self.state = env, agent, state
        low, high = env.action_space.low, env.action_space.high
        self.action = action or (lambda u: np.clip(u, low, high).astype(env.action_space.dtype))

    def episode(self, seed: int, learn: bool = True) -> Episode:
        """Run one episode from env.reset(seed=seed). learn=False runs the current theta
        without logging or updating (an evaluation)."""
        agent, upd = self.agent, self.agent.updater
        obs, _ = self.env.reset(seed=seed)
        s = self.state(obs)
        agent.reset()
        states, controls, ret, t, before = [s], [], 0.0, 0, agent.updates
        while True:
            u = agent.act(s, t) if learn else agent.policy(s, t)
            obs, reward, terminated, truncated, _ = self.env.step(self.action(u))
            s = self.state(obs)
            if learn:
                agent.observe(s)
            states.append(s)
            controls.append(u)
            ret += float(reward)
            t += 1
            if terminated or truncated:
                break
        s, u = np.stack(states), np.stack(controls)
        ref = (
            np.zeros_like(s)
            if agent.reference is None
            else np.stack([agent.reference(i) for i in range(t + 1)])
        )
        c = costs_lib.step_costs(
            upd.cost, upd.cost_params, s, ref, u, np.zeros(upd.m), np.arange(t + 1)
        )
        return Episode(float(np.sum(c)), ret, t, agent.updates - before)

    def run(self, seeds, learn: bool = True) -> list[Episode]:
        """One episode per seed, in order."""
        return [self.episode(int(seed), learn) for seed in seeds]
