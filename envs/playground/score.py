"""Scoring learned policies by MuJoCo Playground itself: its reset, its step, its reward, over
its own episode length (1000 control steps), as brax's evaluator scores a Playground policy.

For each method and seed i, ``episodes`` episodes from ``env.reset(k_j)``, keys k_j =
``split(PRNGKey(SEED0 + i), episodes)`` (keys the learner never draws: it splits its own from
the run's seed), with the task's policy on the state Playground holds:

    a_t = clip(theta^T phi(s_t), ctrlrange),  s_t = observe(qpos_t, qvel_t, *carried_t)
    return = sum_t reward_t  over the 1000 steps, a step's reward counted while no earlier
             step was done (Playground's done: a NaN state), as brax's EpisodeWrapper sums it

Per method: the mean over seeds of each seed's mean return, its 95% Student-t CI over seeds
(:func:`pgsd_jax.stats.mean_ci_floats`). All episodes of all seeds run in one jitted, vmapped
``lax.scan``.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from pgsd_jax import stats
from pgsd_jax.core import policy as P
from pgsd_jax.core.problem import Problem, policy_of
from pgsd_jax.envs.mjcf.model import ctrl_range
from pgsd_jax.envs.playground import load
from pgsd_jax.envs.playground import task as pg_task

SEED0 = 1_000_000
FILE = "playground_scores.json"


@functools.partial(jax.jit, static_argnames=("env_id", "length"))
def returns(problem: Problem, env_id: str, thetas, keys, length: int):
    """(N,) Playground returns of N episodes, episode j with theta ``thetas[j]`` from
    ``env.reset(keys[j])``, ``length`` steps each (module docstring)."""
    env = load.load_env(env_id)
    task, apply = problem.task, policy_of(problem).apply
    low, high = ctrl_range(env.mj_model)
    fields = pg_task.SPECS[env_id].carry

    def one(theta, key):
        def body(carry, t):
            state, total, dead = carry
            s = task.observe(problem.params, pg_task.of_state(state, fields), t)
            u = jnp.clip(apply(theta, task.features(problem.params, s, t)), low, high)
            state = env.step(state, u.astype(state.data.qpos.dtype))
            total = total + jnp.where(dead, 0.0, state.reward)
            return (state, total, dead | (state.done > 0)), None

        start = (env.reset(key), jnp.zeros(()), jnp.zeros((), bool))
        (_, total, _), _ = jax.lax.scan(body, start, jnp.arange(length))
        return total

    return jax.vmap(one)(thetas, keys)


def episode_keys(seed: int, episodes: int) -> jax.Array:
    """(episodes, 2) the reset keys of a seed's scoring episodes (module docstring)."""
    return jax.random.split(jax.random.PRNGKey(SEED0 + seed), episodes)


def seed_returns(problem: Problem, env_id: str, theta, episodes: int, length: int):
    """(seeds,) each seed's mean Playground return over ``episodes`` episodes, NaN for a seed
    whose theta (every leaf (seeds, ...): (seeds, k, m) for the linear policy) is not finite."""
    finite = P.finite_seeds(theta)
    ok = np.flatnonzero(finite)
    out = np.full(len(finite), np.nan)
    if ok.size:
        keys = jnp.concatenate([episode_keys(int(i), episodes) for i in ok])
        th = P.repeat_seeds(P.take_seeds(theta, ok), episodes)
        ret = np.asarray(returns(problem, env_id, th, keys, length))
        out[ok] = ret.reshape(len(ok), episodes).mean(1)
    return out


def _mean_theta(theta):
    """The mean theta over the seeds whose theta is finite, as lists (for the linear policy the
    (k, m) gain; a pytree's leaves likewise; None if no seed is finite)."""
    ok = P.finite_seeds(theta)
    if not ok.any():
        return None
    return jax.tree.map(lambda a: np.mean(np.asarray(a, float)[ok], 0).tolist(), theta)


def score(problem: Problem, env_id: str, thetas: dict, episodes: int, hists=None, every=0):
    """{method: {"return": mean, "ci": [lo, hi], "episodes": n per seed, "seed_returns": [...],
    "episode_length": steps, "theta_mean": the linear gain's (k, m) mean over the seeds}}
    for thetas {method: every leaf (seeds, ...)} (a seed whose theta is not finite is left
    out of the mean; one the learner froze at its divergence is scored at the theta it froze
    with). With ``hists`` {method: (seeds, U, k, m)} and ``every`` > 0, also the
    learning curve by Playground's return: "eval_steps" (the learner's steps) and
    "eval_returns" (seeds, points), ``episodes`` episodes per seed at each point."""
    length = load.episode_length(env_id)
    out = {}
    for name, theta in thetas.items():
        per_seed = seed_returns(problem, env_id, theta, episodes, length)
        mean, lo, hi = stats.mean_ci_floats(per_seed)
        out[name] = {
            "return": mean,
            "ci": [lo, hi],
            "episodes": episodes,
            "episode_length": length,
            "seed_returns": [None if not np.isfinite(r) else float(r) for r in per_seed],
            "theta_mean": _mean_theta(theta),
        }
        if hists and every and name in hists:
            hist = hists[name]  # every leaf (seeds, U, ...)
            steps = np.arange(every, P.update_count(hist) * problem.H + 1, every)
            curve = [
                seed_returns(
                    problem, env_id, P.at_update(hist, s // problem.H - 1), episodes, length
                )
                for s in steps
            ]
            out[name]["eval_steps"] = steps.tolist()
            out[name]["eval_returns"] = np.asarray(curve).T.tolist()
    return out


def benchmark_scores(cfg, problem: Problem, thetas: dict, hists: dict | None = None):
    """What ``pgsd run`` writes beside results.npz for a Playground task:
    (``playground_scores.json``, :func:`score` of the start theta0 (entry ``"start"``) and
    every method's final theta, ``cfg.env.score_episodes`` episodes per seed); None when that
    is 0."""
    env = cfg.env
    if env.score_episodes == 0:
        return None
    seeds = max((P.seed_count(th) for th in thetas.values()), default=cfg.seeds)
    start = {"start": P.as_seeds(problem.theta0, seeds)}
    return FILE, {
        "id": env.id,
        "methods": score(
            problem, env.id, {**start, **thetas}, env.score_episodes, hists, env.score_every
        ),
    }
