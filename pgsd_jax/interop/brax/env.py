"""The tasks as brax environments (``brax.envs.Env``), and the evaluation env of the trainers.

For a task's Problem (dynamics, reference, features, cost, noise), one environment step is

    x_{t+1} = step(x_t, a_t + w_t),   w_t ~ N(0, diag(noise_std^2))      (noise key in state.info)
    reward  = -(c_state(t+1, s_{t+1} - s*_{t+1}) + c_control(t, a_t, a_{t-1}))   = -cost
    obs     = phi(s_{t+1}, t+1)  (observation="features", the default)   or  s_{t+1} ("state")

which is exactly the one-step cost the PGSD learner logs (``costs.step_costs``), so returns are
comparable with its curves. ``done`` is 0 for a task without a terminal state (brax's
EpisodeWrapper ends episodes). A task that can terminate (``Task.episode.terminated``: the
Gymnasium pendulums) sets ``done`` at its first terminal state s_{t+1}, and that step's reward
also carries the learner's dead cost of the steps the episode no longer runs:

    reward = -(cost + dead_cost * max(L - (t+1), 0))    at a terminal s_{t+1}, L = episode.length

so over an episode of L steps (brax's ``episode_length`` = L; brax stops adding rewards after
``done``) the return is minus the episode cost the learner logs (masked steps at dead_cost
each) and minus L times its evaluation cost (``learning.evaluation``). ``pipeline_state`` holds
x, t and the last action, so brax's AutoResetWrapper restarts all three (at the start it drew
for that env: brax's wrapper replays the first reset, it does not draw a new one); the noise
key lives in ``info`` and keeps running.

The evaluation env (:func:`eval_env`) is the same env with the learner's evaluation noise: at
reset it draws the start from key_init and the whole noise sequence w (steps, m) from key_noise,
(key_init, key_noise) = split(key), as ``learning.evaluation.evaluate_steps`` does, and applies
w[t] at step t. With :func:`wrap_fn` replacing the reset keys of brax's Evaluator by fixed
evaluation keys, ``-eval/episode_reward / steps`` is the learner's ``evaluate`` cost.

:func:`pgsd_jax.experiments.tasks.register_brax` registers every task of ``envs.names()`` with
brax as ``"pgsd-<task>"`` (brax is optional, so nothing registers at import).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from pgsd_jax.core.problem import Problem
from pgsd_jax.core.rollout import sample_noise
from pgsd_jax.interop.brax.compat import brax_envs, brax_training

OBSERVATIONS = ("features", "state")


def _env_class():
    _, base = brax_envs()

    class TaskEnv(base.Env):
        """A task's Problem as a brax Env; observation: "features" (phi, k) or "state" (s, n)."""

        def __init__(self, problem: Problem, observation: str = "features"):
            if observation not in OBSERVATIONS:
                raise ValueError(
                    f"observation: expected one of {OBSERVATIONS}, got {observation!r}"
                )
            if not isinstance(problem, Problem):
                raise ValueError(f"problem: expected a pgsd_jax.Problem, got {problem!r}")
            self.problem, self.observation = problem, observation

        def _obs(self, s, t):
            p = self.problem
            return p.task.features(p.params, s, t) if self.observation == "features" else s

        def reset(self, rng):
            p = self.problem
            k_init, k_noise = jax.random.split(rng)
            x = p.task.init(p.params, k_init)
            x = jax.tree.map(lambda a: jax.lax.convert_element_type(a, jnp.asarray(a).dtype), x)
            t = jnp.zeros((), jnp.int32)
            s = p.task.observe(p.params, x, t)
            zero = jnp.zeros((), s.dtype)
            return base.State(
                pipeline_state={"x": x, "t": t, "u_prev": jnp.zeros(p.task.m, s.dtype)},
                obs=self._obs(s, t),
                reward=zero,
                done=zero,
                metrics={"cost": zero},
                info=self._noise_info(k_noise),
            )

        def _noise_info(self, k_noise):
            """The info of a reset state: the key the control noise is drawn from."""
            return {"noise_key": k_noise}

        def _noise(self, state, dtype):
            """(w (m,), info): this step's control noise and the info to carry on."""
            key, k_w = jax.random.split(state.info["noise_key"])
            w = self.problem.noise_std * jax.random.normal(k_w, (self.problem.task.m,), dtype)
            return w, {**state.info, "noise_key": key}

        def step(self, state, action):
            p, ps = self.problem, state.pipeline_state
            w, info = self._noise(state, action.dtype)
            x = p.task.step(p.params, ps["x"], action + w)
            t = ps["t"] + 1
            s = p.task.observe(p.params, x, t)
            e = s - p.task.reference(p.params, t)
            cost = p.cost.state(p.cost_params, t, e) + p.cost.control(
                p.cost_params, ps["t"], action, ps["u_prev"]
            )
            cost, done = self._terminal(cost, s, t)
            return state.replace(
                pipeline_state={"x": x, "t": t, "u_prev": action},
                obs=self._obs(s, t),
                reward=-cost,
                done=done.astype(state.done.dtype),
                metrics={**state.metrics, "cost": cost},
                info=info,
            )

        def _terminal(self, cost, s, t):
            """(cost with the dead cost of the steps left after a terminal s at step t, done
            ()): the module docstring's rule; (cost, False) where the task cannot end."""
            episode = self.problem.task.episode
            if episode is None or episode.terminated is None:
                return cost, jnp.zeros((), bool)
            term = episode.terminated(self.problem.params, s)
            left = jnp.maximum(episode.length - t, 0).astype(cost.dtype)
            return jnp.where(term, cost + episode.dead_cost * left, cost), term

        @property
        def observation_size(self) -> int:
            t = self.problem.task
            return t.k if self.observation == "features" else t.n

        @property
        def action_size(self) -> int:
            return self.problem.task.m

        @property
        def backend(self) -> str:
            return "mjx"

    return TaskEnv


@functools.cache
def env_class():
    """The brax Env class of the tasks, ``TaskEnv`` (defined on first use: importing brax
    takes seconds)."""
    return _env_class()


def make_env(problem: Problem, observation: str = "features"):
    """A brax Env of a built ``problem``: observations (k,) phi or (n,) s, actions (m,)
    (:func:`pgsd_jax.experiments.tasks.brax_env` builds one from a task name)."""
    return env_class()(problem=problem, observation=observation)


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
    b = brax_training()
    keys = jnp.asarray(eval_keys)
    EvalEnv = _eval_env_class()

    class FixedResetKeys(b.Wrapper):
        def reset(self, rng):
            if rng.shape[0] != keys.shape[0]:
                raise ValueError(
                    f"num_eval_envs: expected {keys.shape[0]} (one per evaluation key), "
                    f"got {rng.shape[0]}"
                )
            return self.env.reset(keys)

    def wrap(env, episode_length=1000, action_repeat=1, randomization_fn=None):
        wrapped = b.wrap(env, episode_length, action_repeat, randomization_fn)
        return FixedResetKeys(wrapped) if isinstance(env, EvalEnv) else wrapped

    return wrap
