"""Worked example: PGSD on Gymnasium's Reacher-v5 through the ask/tell loop, from logged states.

    python examples/gym_reacher.py [--seeds 10] [--episodes 100] [--alpha 0.01] [--H 10]
        [--Qv 0.2] [--R 0.2] [--eval-episodes 20] [--out DIR]

Reacher-v5 (MuJoCo): a planar two-joint arm whose fingertip must reach a random target within
0.2 m; 50 steps per episode, torques in [-1, 1]. Nothing about its dynamics is given to PGSD.

* State s (n = 4): the joint-angle errors to the target's inverse kinematics and the joint
  velocities, s = (wrap(q1 - q1*), q2 - q2*, dq1, dq2), read from the observation (cos, sin of
  the angles, target position, velocities). Reference 0: the cost sees the errors directly.
* Cost: 1/2 (e1^2 + e2^2) + 1/2 Qv (dq1^2 + dq2^2) + 1/2 R |u|^2, Qv = 0.2, R = 0.2.
* S = [[1, 0], [0, 1], [1, 0], [0, 1]]: each joint is moved mostly by its own torque, with sign
  +1 (the paper's choice for its arm). The coupling through the mass matrix is what S ignores.
* Features phi = (e1, e2, dq1 / 10, dq2 / 10): u = theta^T phi, theta (4, 2) starts as a weak,
  underdamped PD controller (kp = 0.05, kd = 0.005 per joint).
* H = 10 (five updates per episode, 0.2 s each), plain SGD, alpha = 0.01.

Why Qv > 0 and H = 10: with the cost on the angles alone and H = 5 (0.1 s), a window cannot
see the overshoot that follows it, and PGSD raised the gains without damping: the evaluation
cost went up (61 -> 77 with alpha 0.01, R = 2, 2 seeds x 30 episodes) and the return fell
(-6.1 -> -24.7). Weighting the velocities (their row of S says the own torque raises them)
makes each window pay for speed, and H = 10 lets it see more of the motion.

Each seed learns over ``--episodes`` training episodes; its initial and learned theta are both
scored on the same held-out evaluation episodes (``--eval-episodes``, env seeds 10000 on, never
trained on): the PGSD cost and Gymnasium's own return. What it shows: the learned theta's
evaluation cost is below the initial one's on every seed and the return rises
(tests/test_examples.py runs it with 2 seeds x 20 episodes and checks both). Writes
DIR/summary.json (means with 95% CIs over seeds, each seed's numbers, with provenance).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import sys
import time
from pathlib import Path

import numpy as np
import optax

from pgsd_jax import AskTell, TraceUpdater, files, stats
from pgsd_jax.experiments import provenance
from pgsd_jax.interop.gym_adapter import GymLoop

with contextlib.redirect_stdout(io.StringIO()):  # MuJoCo/gymnasium import chatter
    import gymnasium as gym

L1, L2 = 0.1, 0.11  # reacher.xml: link0 0.1 m, fingertip 0.11 m beyond the elbow
KP, KD, VSCALE = 0.05, 0.005, 10.0
S = [[1, 0], [0, 1], [1, 0], [0, 1]]
EVAL_SEED = 10_000  # evaluation episodes use env seeds from here: never trained on
STEPS_PER_EPISODE = 50


def wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def target_angles(x, y):
    """Inverse kinematics of the fingertip at (x, y), elbow angle >= 0."""
    c2 = np.clip((x * x + y * y - L1**2 - L2**2) / (2 * L1 * L2), -1.0, 1.0)
    q2 = np.arccos(c2)
    q1 = np.arctan2(y, x) - np.arctan2(L2 * np.sin(q2), L1 + L2 * np.cos(q2))
    return q1, q2


def state(obs):
    """s = (wrap(q1 - q1*), q2 - q2*, dq1, dq2) from Reacher-v5's 10 observations."""
    q = np.arctan2(obs[2:4], obs[0:2])
    q1s, q2s = target_angles(obs[4], obs[5])
    return np.array([wrap(q[0] - q1s), q[1] - q2s, obs[6], obs[7]])


def features(s, t):
    return np.array([s[0], s[1], s[2] / VSCALE, s[3] / VSCALE])


def theta0():
    th = np.zeros((4, 2))
    th[0, 0] = th[1, 1] = -KP
    th[2, 0] = th[3, 1] = -KD * VSCALE
    return th


def learn(seeds=10, episodes=100, alpha=0.01, R=0.2, H=10, Qv=0.2, eval_episodes=20) -> dict:
    """Each seed: score theta0 on the evaluation episodes, learn over ``episodes`` training
    episodes (env seeds seed * episodes + 0 .. episodes - 1), score the learned theta on the
    same evaluation episodes. Returns per seed (seeds,) arrays: eval_cost_initial,
    eval_cost_learned, eval_return_initial, eval_return_learned, train_cost_first10,
    train_cost_last10 (means over the episodes), and the last seed's learned theta (4, 2)."""
    env = gym.make("Reacher-v5")
    updater = TraceUpdater(S, optax.sgd(alpha), Q=[1, 1, Qv, Qv], R=[R, R])
    agent = AskTell(updater, theta0(), features, H=H)
    loop = GymLoop(env, agent, state)
    eval_seeds = EVAL_SEED + np.arange(eval_episodes)
    rows = []
    for seed in range(seeds):
        agent.restart()
        before = loop.run(eval_seeds, learn=False)
        train = loop.run(seed * episodes + np.arange(episodes), learn=True)
        after = loop.run(eval_seeds, learn=False)
        rows.append(
            [
                np.mean([e.cost for e in before]),
                np.mean([e.cost for e in after]),
                np.mean([e.ret for e in before]),
                np.mean([e.ret for e in after]),
                np.mean([e.cost for e in train[:10]]),
                np.mean([e.cost for e in train[-10:]]),
            ]
        )
    r = np.array(rows).T
    keys = ("eval_cost_initial", "eval_cost_learned", "eval_return_initial")
    keys += ("eval_return_learned", "train_cost_first10", "train_cost_last10")
    return {**dict(zip(keys, r, strict=True)), "theta": np.asarray(agent.theta)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--episodes", type=int, default=100, help="training episodes per seed")
    p.add_argument("--alpha", type=float, default=0.01)
    p.add_argument("--R", type=float, default=0.2, help="control weight")
    p.add_argument("--eval-episodes", type=int, default=20)
    p.add_argument("--H", type=int, default=10, help="steps per update (50 = one episode)")
    p.add_argument("--Qv", type=float, default=0.2, help="weight of the joint velocities")
    p.add_argument("--out", default="runs/gym_reacher")
    args = p.parse_args(argv)
    settings = {
        "env": "Reacher-v5",
        "seeds": args.seeds,
        "training_episodes_per_seed": args.episodes,
        "alpha": args.alpha,
        "H": args.H,
        "Q": [1, 1, args.Qv, args.Qv],
        "R": [args.R, args.R],
        "S": S,
        "eval_episodes": args.eval_episodes,
    }
    start = time.perf_counter()
    r = learn(args.seeds, args.episodes, args.alpha, args.R, args.H, args.Qv, args.eval_episodes)
    ci = stats.mean_ci_floats
    summary = {
        **settings,
        "steps_per_seed": args.episodes * STEPS_PER_EPISODE,
        "eval_cost_initial_mean_ci": ci(r["eval_cost_initial"]),
        "eval_cost_learned_mean_ci": ci(r["eval_cost_learned"]),
        "eval_cost_ratio_learned_over_initial_mean_ci": ci(
            r["eval_cost_learned"] / r["eval_cost_initial"]
        ),
        "eval_return_initial_mean_ci": ci(r["eval_return_initial"]),
        "eval_return_learned_mean_ci": ci(r["eval_return_learned"]),
        "train_cost_first10_episodes_mean_ci": ci(r["train_cost_first10"]),
        "train_cost_last10_episodes_mean_ci": ci(r["train_cost_last10"]),
        "per_seed": {k: v.tolist() for k, v in r.items() if k != "theta"},
        "learned_theta_last_seed": r["theta"].tolist(),
        "wall_s": round(time.perf_counter() - start, 1),
        "provenance": provenance.stamp(config=settings),
    }
    files.save_json(Path(args.out) / "summary.json", files.json_safe(summary))
    for k, v in summary.items():
        if k not in ("provenance", "per_seed"):
            print(f"{k}: {v}")
    print(f"wrote {Path(args.out) / 'summary.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
