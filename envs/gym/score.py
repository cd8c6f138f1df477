"""Scoring learned policies by Gymnasium itself: ``gymnasium.make(id)`` (its wrappers: time
limit, order enforcing, the env checker), its reward, its resets, MuJoCo C.

For each method and seed i, ``episodes`` episodes from ``env.reset(seed=SEED0 + i * episodes
+ j)`` (seeds never used by the learner, which draws its own resets from JAX keys), each run
until Gymnasium says terminated or truncated, with the task's own policy on the simulator
state Gymnasium holds:

    s = observe(params, (data.qpos, data.qvel), t),  a = clip(theta^T phi(s, t), action box)

Return of an episode: the sum of Gymnasium's rewards. Per method: the mean over seeds of each
seed's mean return, its 95% Student-t CI over seeds (:func:`pgsd_jax.stats.mean_ci_floats`),
against ``gymnasium.spec(id).reward_threshold``. The episodes of one seed run in lockstep:
one jitted call computes all their actions per step.

Steps to the threshold (``env.score_every`` > 0, from the learner's per-update parameters
``M_theta_hist``): every ``score_every`` learner steps, the parameters after the update that
ends there are scored the same way on ``score_every_episodes`` episodes per seed (all seeds'
episodes in lockstep); a seed's ``env_steps_to_threshold`` is the first of these points from
which its mean return stays at or above the threshold at every later point, the final
policy's score included, or None where it never does. The steps are the learner's budget
(``steps``: a window's steps after a termination, masked, count too).
"""

from __future__ import annotations

import jax
import numpy as np

from pgsd_jax import stats
from pgsd_jax.core import policy as P
from pgsd_jax.core.problem import Problem, policy_of
from pgsd_jax.envs.gym import common

SEED0 = 1_000_000
FILE = "gym_scores.json"


@jax.jit
def _actions(problem: Problem, theta, qpos, qvel, t):
    """(N, m) controls of thetas (every leaf (N, ...): (N, k, m) for the linear policy), one
    per env, at N states qpos (N, nq), qvel (N, nv), step t."""
    task, apply = problem.task, policy_of(problem).apply

    def one(th, qp, qv):
        s = task.observe(problem.params, (qp, qv), t)
        return apply(th, task.features(problem.params, s, t))

    return jax.vmap(one)(theta, qpos, qvel)


def returns(problem: Problem, env_id: str, theta, episodes: int, seed: int, envs=None):
    """(episodes,) Gymnasium returns and (episodes,) lengths of theta ((k, m), or any policy's
    pytree) from env seeds SEED0 + seed * episodes + j. ``envs``: ``episodes`` made envs to
    reuse (made if None)."""
    thetas = P.as_seeds(theta, episodes)
    env_seeds = SEED0 + seed * episodes + np.arange(episodes)
    return returns_each(problem, env_id, thetas, env_seeds, envs)[:2]


def returns_each(problem: Problem, env_id: str, thetas, env_seeds, envs=None):
    """(N,) Gymnasium returns, (N,) lengths and (N, nq) the largest |qpos| of each episode
    (after a step) of N episodes run in lockstep, episode j with seed j of ``thetas`` (every
    leaf (N, ...)) from ``env.reset(seed=env_seeds[j])``. ``envs``: at least N made envs to
    reuse (made if None)."""
    n = len(env_seeds)
    if envs is None:
        envs = [common.gymnasium().make(env_id) for _ in range(n)]
    envs = envs[:n]
    space = envs[0].action_space
    total = np.zeros(n)
    length = np.zeros(n, np.int64)
    live = np.ones(n, bool)
    peak = None
    for env, env_seed in zip(envs, env_seeds, strict=True):
        env.reset(seed=int(env_seed))
    t = 0
    while live.any():
        idx = np.flatnonzero(live)
        data = [envs[j].unwrapped.data for j in idx]
        qpos = np.stack([d.qpos for d in data])
        qvel = np.stack([d.qvel for d in data])
        u = _actions(problem, P.take_seeds(thetas, idx), qpos, qvel, np.int32(t))
        u = np.clip(np.asarray(u, np.float64), space.low, space.high).astype(space.dtype)
        for a, j in zip(u, idx, strict=True):
            _, reward, terminated, truncated, _ = envs[j].step(a)
            total[j] += float(reward)
            length[j] += 1
            qpos = np.abs(envs[j].unwrapped.data.qpos)
            if peak is None:
                peak = np.zeros((n, len(qpos)))
            peak[j] = np.maximum(peak[j], qpos)
            if terminated or truncated:
                live[j] = False
        t += 1
    return total, length, peak


def stays_from(values, threshold: float) -> int | None:
    """The first index i with values[j] >= threshold for every j >= i (None: the last value is
    below it, or NaN)."""
    ok = np.asarray(values, float) >= threshold
    if not ok.size or not ok[-1]:
        return None
    below = np.flatnonzero(~ok)
    return int(below[-1] + 1) if below.size else 0


def steps_to_threshold(
    problem: Problem, env_id: str, hist, final, H: int, every: int, episodes: int, envs=None
) -> dict:
    """{"eval_steps": [P points], "eval_returns": [seeds][P], "env_steps_to_threshold":
    [seeds]} (module docstring) from the per-update parameters ``hist`` (every leaf (seeds, U,
    ...): (seeds, U, k, m) for the linear policy),
    update u ending at learner step (u + 1) H, and each seed's final-policy mean return
    ``final`` (seeds,). Points every ``every`` steps (a multiple of H), the last at most U H."""
    seeds, updates = P.seed_count(hist), P.update_count(hist)
    steps = np.arange(every, updates * H + 1, every)
    threshold = common.threshold(env_id)
    curve = np.full((seeds, len(steps)), np.nan)
    for p, step in enumerate(steps):
        th = P.at_update(hist, step // H - 1)  # each seed's after the update ending there
        ok = np.flatnonzero(P.finite_seeds(th))
        if not ok.size:
            continue
        thetas = P.repeat_seeds(P.take_seeds(th, ok), episodes)
        env_seeds = (SEED0 + ok[:, None] * episodes + np.arange(episodes)).ravel()
        ret = returns_each(problem, env_id, thetas, env_seeds, envs)[0]
        curve[ok, p] = ret.reshape(len(ok), episodes).mean(1)
    out = {"eval_steps": steps.tolist(), "eval_returns": [[_num(x) for x in r] for r in curve]}
    if threshold is not None:
        at = [*steps.tolist(), updates * H]  # the final policy: after the last update
        reached = []
        for row, last in zip(curve, final, strict=True):
            i = stays_from([*row, last], threshold)
            reached.append(None if i is None else int(at[i]))
        out["env_steps_to_threshold"] = reached
    return out


def _present(rows: list) -> list:
    return [r for r in rows if r is not None]


def _num(x: float) -> float | None:
    return None if not np.isfinite(x) else float(x)


def score(
    problem: Problem,
    env_id: str,
    thetas: dict,
    episodes: int,
    progress=None,
    hists: dict | None = None,
    every: int = 0,
    every_episodes: int = 0,
) -> dict:
    """{method: {"return": mean, "ci": [lo, hi], "threshold": t, "episodes": n per seed,
    "seed_returns": [...], "mean_length": steps, "max_abs_qpos": [nq] (the largest |qpos| in any of
    its episodes: the pendulum's cart against its rail's +-1 m), "seed_max_abs_qpos": [per seed
    [nq], None for a diverged one]}} for thetas {method: every leaf (seeds, ...)}
    (a seed whose theta is not finite is left out; one the learner froze at its divergence is
    scored at the theta it froze with). With ``hists`` {method: (seeds, U, k, m)} and ``every`` >
    0, each method's entry also holds :func:`steps_to_threshold`'s, ``every_episodes`` episodes per
    seed at each point. ``progress(method)`` after each method."""
    gym = common.gymnasium()
    seeds = max((P.seed_count(th) for th in thetas.values()), default=0)
    n_envs = max(episodes, seeds * every_episodes if hists and every else 0)
    envs = [gym.make(env_id) for _ in range(n_envs)]
    threshold = common.threshold(env_id)
    out = {}
    try:
        for name, theta in thetas.items():
            seed_mean, lengths, peaks = [], [], []
            for i, finite in enumerate(P.finite_seeds(theta)):
                if not finite:
                    seed_mean.append(np.nan)
                    peaks.append(None)
                    continue
                thetas_i = P.repeat_seeds(P.take_seeds(theta, i), episodes)
                env_seeds = SEED0 + i * episodes + np.arange(episodes)
                ret, n, peak = returns_each(problem, env_id, thetas_i, env_seeds, envs)
                seed_mean.append(float(np.mean(ret)))
                lengths.append(float(np.mean(n)))
                peaks.append(peak.max(0))
            mean, lo, hi = stats.mean_ci_floats(seed_mean)
            out[name] = {
                "return": mean,
                "ci": [lo, hi],
                "threshold": threshold,
                "episodes": episodes,
                "seed_returns": seed_mean,
                "mean_length": float(np.mean(lengths)) if lengths else float("nan"),
                "max_abs_qpos": np.max(live, 0).tolist() if (live := _present(peaks)) else None,
                "seed_max_abs_qpos": [None if p is None else p.tolist() for p in peaks],
            }
            if hists and every and name in hists:
                out[name]["every_episodes"] = every_episodes
                out[name].update(
                    steps_to_threshold(
                        problem,
                        env_id,
                        hists[name],
                        seed_mean,
                        problem.H,
                        every,
                        every_episodes,
                        envs,
                    )
                )
            if progress:
                progress(name)
    finally:
        for env in envs:
            env.close()
    return out


def benchmark_scores(cfg, problem: Problem, thetas: dict, hists: dict | None = None):
    """What ``pgsd run`` writes beside results.npz for a Gymnasium task: (``gym_scores.json``,
    :func:`score` of every method's final theta, ``cfg.env.score_episodes`` episodes per
    seed, and of the start ``problem.theta0`` (entry ``"start"``: what learning adds, on the
    same episodes), and with ``hists`` (every method's M_theta_hist) the steps to the
    threshold, every ``cfg.env.score_every`` steps); None when ``score_episodes`` is 0."""
    if cfg.env.score_episodes == 0:
        return None
    env = cfg.env
    seeds = max((P.seed_count(th) for th in thetas.values()), default=cfg.seeds)
    start = {"start": P.as_seeds(problem.theta0, seeds)}
    return FILE, score(
        problem, env.id, {**start, **thetas}, env.score_episodes, hists=hists,
        every=env.score_every, every_episodes=env.score_every_episodes,
    )  # fmt: skip
