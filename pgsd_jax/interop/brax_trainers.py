"""brax's PPO and ARS trainers on a task, as model-free peers of PGSD, scored as the learner is.

Both trainers run unchanged (``brax.training.agents.ppo.train``, ``brax.training.agents.ars.train``)
on the task's brax Env (:mod:`pgsd_jax.interop.brax_env`, reward = -cost, observation = phi);
this module only supplies their network factories, their evaluation environment and a
``progress_fn``. Policies:

    PPO "linear"  a ~ N(theta^T phi, diag(exp(log_std))^2): theta (k, m) starts at theta0,
                  log_std (m,) at log(init_std); brax's "normal" distribution (no tanh); the
                  critic is brax's value MLP (``value_hidden`` layers, brax's default 256 x 5)
    PPO "mlp"     brax's default ``make_ppo_networks`` (policy 32 x 4 swish, tanh-squashed
                  Gaussian, so |a| < 1; critic 256 x 5): it cannot start at theta0
    PPO "mlp_normal"  the same MLP with brax's other distribution option
                  (``distribution_type="normal"``, ``noise_std_type="log"``): unbounded actions
    ARS           brax's own linear policy a = theta^T phi (``ars.networks``), whose init is
                  zeros; the factory here returns the same apply with init = theta0

Evaluation is the learner's (``learning.evaluation.evaluate``): the mean one-step cost of an
``episode_length``-step pass from the start, one pass per fixed evaluation key, with the
deterministic policy (PPO: the mean). brax's own Evaluator computes it, at every point it calls
``progress_fn``: the evaluation env draws the start from key_init and the whole noise sequence
w (episode_length, m) from key_noise exactly as ``evaluate_steps`` does
((key_init, key_noise) = split(key), w from ``rollout.sample_noise``), and a wrapper replaces the
Evaluator's fresh reset keys by the fixed ones. So

    cost = -eval/episode_reward / episode_length   (mean over the evaluation keys)

equals ``mean(evaluate(problem, theta, keys, episode_length)[0])`` for the linear policies
(``tests/test_brax_peers.py`` checks it at theta0).

Training episodes are ``episode_length`` steps from the task's start too (brax's EpisodeWrapper
and AutoResetWrapper); the training envs' noise is the Env's own running stream.

Environment steps are brax's own count (``num_steps`` passed to progress_fn): PPO counts
num_envs * unroll_length per rollout, ARS 2 * number_of_directions * episode_length per update.
Wall time is brax's ``training/walltime`` (training epochs only, the first one's compile
included; evaluations excluded).
"""

from __future__ import annotations

import contextlib
import functools
import io
import time
from collections.abc import Callable, Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pgsd_jax.core.problem import Problem
from pgsd_jax.core.rollout import sample_noise
from pgsd_jax.interop.brax_env import brax_jax_compat, env_class, make_env

POLICIES = ("linear", "mlp", "mlp_normal")
# The settings the comparison on docs/peers.md held fixed (not tuned), for scripts/brax_peers.py
# and bench.py's peers section alike: small PPO batches for a CPU (brax's other defaults), the
# linear PPO's exploration and critic, ARS's directions.
PPO_CPU = dict(num_envs=64, batch_size=64, unroll_length=10, num_minibatches=8)
PPO_LINEAR = dict(init_std=0.1, value_hidden=(64, 64))
ARS_DIRECTIONS = dict(number_of_directions=8, top_directions=4)


@functools.cache
def _brax_training():
    """brax's trainer modules (importing them imports MJX, which prints "Failed to import
    warp": swallowed as in ``brax_env.brax_modules``)."""
    with contextlib.redirect_stdout(io.StringIO()):
        # deferred import: brax is an optional dependency (the [peers] extra)
        from brax.envs import training as env_training
        from brax.envs.base import Wrapper

        # deferred import: as above (brax's networks and distributions)
        from brax.training import distribution, networks

        # deferred import: as above (brax's ARS trainer and its linear policy)
        from brax.training.agents.ars import networks as ars_networks
        from brax.training.agents.ars import train as ars

        # deferred import: as above (brax's PPO trainer and its networks)
        from brax.training.agents.ppo import networks as ppo_networks
        from brax.training.agents.ppo import train as ppo
    return {
        "wrap": env_training.wrap,
        "Wrapper": Wrapper,
        "distribution": distribution,
        "networks": networks,
        "ars_networks": ars_networks,
        "ars": ars,
        "ppo_networks": ppo_networks,
        "ppo": ppo,
    }


class TrainerRun(NamedTuple):
    """One trainer run. steps (E,): environment steps before each evaluation; cost (E,): the
    mean one-step evaluation cost there (module docstring); train_s (E,): brax's training wall
    time so far (compile included, evaluations excluded); theta: (k, m) the final linear policy,
    or None (PPO "mlp"); params: brax's final params tuple; metrics: brax's metrics dicts, one
    per evaluation; total_s: the whole call, evaluations and compiles included."""

    steps: np.ndarray
    cost: np.ndarray
    train_s: np.ndarray
    theta: np.ndarray | None
    params: tuple
    metrics: list
    total_s: float


# -- networks ----------------------------------------------------------------------------------


def _check_theta0(theta0, observation_size, action_size) -> int:
    """The observation size as an int (PPO passes a shape tuple); ValueError if theta0 does not
    map it to the actions."""
    if isinstance(observation_size, tuple | list) and len(observation_size) == 1:
        observation_size = observation_size[0]
    if (observation_size, action_size) != tuple(theta0.shape):
        raise ValueError(
            f"theta0: expected shape ({observation_size}, {action_size}) "
            f"(observations, actions), got {tuple(theta0.shape)}"
        )
    return observation_size


def linear_ppo_networks(
    theta0, init_std: float = 0.1, value_hidden: Sequence[int] = (256,) * 5
) -> Callable:
    """A network_factory for ``brax.training.agents.ppo.train``: the policy
    a ~ N(theta^T obs, diag(exp(log_std))^2), theta (k, m) from theta0, log_std (m,) from
    log(init_std), no squashing; the critic is brax's value MLP with ``value_hidden`` layers.
    Policy params: {"theta": (k, m), "log_std": (m,)}."""
    b = _brax_training()
    theta0 = jnp.asarray(theta0, jnp.float32)
    if not init_std > 0:
        raise ValueError(f"init_std: expected a positive standard deviation, got {init_std!r}")

    def factory(observation_size, action_size, preprocess_observations_fn=None, **_):
        observation_size = _check_theta0(theta0, observation_size, action_size)
        pre = preprocess_observations_fn or (lambda obs, _: obs)
        log_std0 = jnp.full((action_size,), np.log(init_std), jnp.float32)

        def apply(normalizer_params, params, obs):
            mean = pre(obs, normalizer_params) @ params["theta"]
            return mean, jnp.broadcast_to(jnp.exp(params["log_std"]), mean.shape)

        policy = b["networks"].FeedForwardNetwork(
            init=lambda key: {"theta": theta0, "log_std": log_std0}, apply=apply
        )
        value = b["networks"].make_value_network(
            observation_size,
            preprocess_observations_fn=pre,
            hidden_layer_sizes=tuple(value_hidden),
            activation=jax.nn.swish,  # make_ppo_networks' default
        )
        return b["ppo_networks"].PPONetworks(
            policy_network=policy,
            value_network=value,
            parametric_action_distribution=b["distribution"].NormalDistribution(action_size),
        )

    return factory


def linear_ars_network(theta0) -> Callable:
    """A network_factory for ``brax.training.agents.ars.train``: brax's ARS linear policy
    a = theta^T obs (``ars.networks.make_policy_network``'s apply) with init theta0 instead of
    zeros. Policy params: theta (k, m)."""
    b = _brax_training()
    theta0 = jnp.asarray(theta0, jnp.float32)

    def factory(observation_size, action_size, preprocess_observations_fn=None):
        observation_size = _check_theta0(theta0, observation_size, action_size)
        net = b["ars_networks"].make_policy_network(
            observation_size, action_size, preprocess_observations_fn or (lambda obs, _: obs)
        )
        return b["networks"].FeedForwardNetwork(init=lambda key: theta0, apply=net.apply)

    return factory


# -- evaluation --------------------------------------------------------------------------------


@functools.cache
def _eval_env_class():
    TaskEnv = env_class()

    class EvalEnv(TaskEnv):
        """TaskEnv whose noise is the learner's evaluation noise: w (steps, m) drawn at reset
        from the noise key as ``rollout.sample_noise`` draws it, w[t] applied at step t."""

        def __init__(self, problem: Problem, steps: int):
            super().__init__(problem=problem)
            self.steps = int(steps)

        def _noise_info(self, k_noise):
            return {"w": sample_noise(self.problem, k_noise, self.steps)[0]}

        def _noise(self, state, dtype):
            t = jnp.minimum(state.pipeline_state["t"], self.steps - 1)
            return state.info["w"][t].astype(dtype), state.info

    return EvalEnv


def eval_env(problem: Problem, steps: int):
    """The evaluation Env: the task's brax Env with the learner's evaluation noise (module
    docstring), for passes of ``steps`` steps."""
    return _eval_env_class()(problem, steps)


def wrap_fn(eval_keys):
    """A ``wrap_env_fn`` for brax's trainers: brax's training wrappers for every env, and for
    the evaluation env (:func:`eval_env`) a wrapper whose reset ignores the Evaluator's keys and
    uses ``eval_keys`` (E, 2) (num_eval_envs must be E)."""
    b = _brax_training()
    keys = jnp.asarray(eval_keys)
    EvalEnv = _eval_env_class()

    class FixedResetKeys(b["Wrapper"]):
        def reset(self, rng):
            if rng.shape[0] != keys.shape[0]:
                raise ValueError(
                    f"num_eval_envs: expected {keys.shape[0]} (one per evaluation key), "
                    f"got {rng.shape[0]}"
                )
            return self.env.reset(keys)

    def wrap(env, episode_length=1000, action_repeat=1, randomization_fn=None):
        wrapped = b["wrap"](env, episode_length, action_repeat, randomization_fn)
        return FixedResetKeys(wrapped) if isinstance(env, EvalEnv) else wrapped

    return wrap


def _recorder(episode_length: int, progress_fn):
    points, metrics = [], []

    def record(num_steps, m):
        m = {k: float(np.asarray(v)) for k, v in m.items()}
        m["eval/cost"] = -m["eval/episode_reward"] / episode_length
        points.append((int(num_steps), m["eval/cost"], m.get("training/walltime", 0.0)))
        metrics.append(m)
        if progress_fn is not None:
            progress_fn(int(num_steps), m)

    return points, metrics, record


def _finish(points, metrics, params, theta, start):
    steps, cost, train_s = (np.array(c) for c in zip(*points, strict=True))
    return TrainerRun(steps, cost, train_s, theta, params, metrics, time.perf_counter() - start)


def _check(problem, eval_keys, episode_length, num_evals):
    if not isinstance(problem, Problem):
        raise ValueError(f"problem: expected a pgsd_jax.Problem, got {problem!r}")
    if np.ndim(eval_keys) != 2 or np.shape(eval_keys)[1] != 2:
        raise ValueError(f"eval_keys: expected PRNG keys (E, 2), got {np.shape(eval_keys)}")
    if episode_length < 1:
        raise ValueError(f"episode_length: expected a positive step count, got {episode_length}")
    if num_evals < 2:
        raise ValueError(f"num_evals: expected at least 2 (start and end), got {num_evals}")


# -- trainers ----------------------------------------------------------------------------------


def _shared(problem, seed, num_timesteps, episode_length, eval_keys, record) -> dict:
    """The arguments brax's PPO and ARS trainers take alike: the training and evaluation envs
    (the latter on the fixed evaluation keys), the budget, the seed and the progress recorder."""
    return {
        "environment": make_env(problem),
        "num_timesteps": num_timesteps,
        "episode_length": episode_length,
        "seed": seed,
        "eval_env": eval_env(problem, episode_length),
        "num_eval_envs": len(eval_keys),
        "wrap_env_fn": wrap_fn(eval_keys),
        "progress_fn": record,
    }


def run_ppo(
    problem: Problem,
    seed: int,
    num_timesteps: int,
    *,
    eval_keys,
    policy: str = "linear",
    learning_rate: float = 3e-4,
    episode_length: int = 500,
    num_evals: int = 11,
    init_std: float = 0.1,
    value_hidden: Sequence[int] = (256,) * 5,
    progress_fn: Callable[[int, dict], None] | None = None,
    **ppo_kwargs,
) -> TrainerRun:
    """brax PPO on ``problem`` for ``num_timesteps`` environment steps (module docstring).

    policy: "linear" (from theta0), "mlp" (brax's default networks) or "mlp_normal" (the same,
    unsquashed Gaussian; module docstring); eval_keys (E, 2): the
    fixed evaluation keys (num_eval_envs = E); ppo_kwargs go to ``ppo.train`` (num_envs,
    batch_size, unroll_length, num_minibatches, ...). progress_fn(steps, metrics) gets brax's
    metrics with "eval/cost" added at each of the num_evals evaluations (the first at step 0)."""
    _check(problem, eval_keys, episode_length, num_evals)
    if policy not in POLICIES:
        raise ValueError(f"policy: expected one of {POLICIES}, got {policy!r}")
    b = _brax_training()
    if policy == "linear":
        factory = linear_ppo_networks(problem.theta0, init_std, value_hidden)
    elif policy == "mlp":
        factory = b["ppo_networks"].make_ppo_networks
    else:
        factory = functools.partial(
            b["ppo_networks"].make_ppo_networks, distribution_type="normal", noise_std_type="log"
        )
    points, metrics, record = _recorder(episode_length, progress_fn)
    start = time.perf_counter()
    with brax_jax_compat():
        _, params, _ = b["ppo"].train(
            **_shared(problem, seed, num_timesteps, episode_length, eval_keys, record),
            learning_rate=learning_rate,
            network_factory=factory,
            num_evals=num_evals,
            deterministic_eval=True,
            **ppo_kwargs,
        )
    theta = np.asarray(jax.device_get(params[1]["theta"])) if policy == "linear" else None
    return _finish(points, metrics, params, theta, start)


def run_ars(
    problem: Problem,
    seed: int,
    num_timesteps: int,
    *,
    eval_keys,
    step_size: float = 0.015,
    exploration_noise_std: float = 0.025,
    episode_length: int = 500,
    num_evals: int = 11,
    progress_fn: Callable[[int, dict], None] | None = None,
    **ars_kwargs,
) -> TrainerRun:
    """brax ARS from theta0 on ``problem`` for ``num_timesteps`` environment steps (module
    docstring). ars_kwargs go to ``ars.train`` (number_of_directions, top_directions, ...).
    brax's ARS evaluates only after training epochs, so the start (theta0, step 0) is evaluated
    here by the same Evaluator path (a zero-step point, wall time 0) and prepended."""
    _check(problem, eval_keys, episode_length, num_evals)
    b = _brax_training()
    points, metrics, record = _recorder(episode_length, progress_fn)
    start_cost = _start_cost(problem, eval_keys, episode_length)
    record(0, {"eval/episode_reward": -episode_length * start_cost})
    start = time.perf_counter()
    with brax_jax_compat():
        _, params, _ = b["ars"].train(
            **_shared(problem, seed, num_timesteps, episode_length, eval_keys, record),
            step_size=step_size,
            exploration_noise_std=exploration_noise_std,
            network_factory=linear_ars_network(problem.theta0),
            num_evals=num_evals - 1,
            **ars_kwargs,
        )
    return _finish(points, metrics, params, np.asarray(jax.device_get(params[1])), start)


_START_COSTS: dict = {}


def _start_cost(problem: Problem, eval_keys, episode_length: int) -> float:
    """The evaluation cost of theta0 through brax's Evaluator (what ARS does not report);
    remembered per (problem, keys, episode_length), as it is the same for every ARS run."""
    memo = (id(problem), np.asarray(eval_keys).tobytes(), int(episode_length))
    if memo in _START_COSTS and _START_COSTS[memo][0] is problem:
        return _START_COSTS[memo][1]
    b = _brax_training()
    with contextlib.redirect_stdout(io.StringIO()):
        # deferred import: brax is an optional dependency (the [peers] extra)
        from brax.training import acting
    env = wrap_fn(eval_keys)(eval_env(problem, episode_length), episode_length)
    make_policy = b["ars_networks"].make_inference_fn(
        linear_ars_network(problem.theta0)(problem.task.k, problem.task.m)
    )
    evaluator = acting.Evaluator(
        env, make_policy, len(eval_keys), episode_length, 1, jax.random.PRNGKey(0)
    )
    m = evaluator.run_evaluation((None, jnp.asarray(problem.theta0, jnp.float32)), {})
    _START_COSTS[memo] = (problem, -float(m["eval/episode_reward"]) / episode_length)
    return _START_COSTS[memo][1]
