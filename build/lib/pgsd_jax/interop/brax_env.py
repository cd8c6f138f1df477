"""The tasks as brax environments (``brax.envs.Env``), and a linear policy for brax's trainers.

For a task's Problem (dynamics, reference, features, cost, noise), one environment step is

    x_{t+1} = step(x_t, a_t + w_t),   w_t ~ N(0, diag(noise_std^2))      (noise key in state.info)
    reward  = -(c_state(t+1, s_{t+1} - s*_{t+1}) + c_control(t, a_t, a_{t-1}))   = -cost
    obs     = phi(s_{t+1}, t+1)  (observation="features", the default)   or  s_{t+1} ("state")

which is exactly the one-step cost the PGSD learner logs (``costs.step_costs``), so returns are
comparable with its curves. ``done`` is always 0: the tasks have no terminal state (brax's
EpisodeWrapper ends episodes). ``pipeline_state`` holds x, t and the last action, so brax's
AutoResetWrapper restarts all three; the noise key lives in ``info`` and keeps running.

:func:`pgsd_jax.experiments.tasks.register_brax` registers every task of ``envs.names()`` with
brax as ``"pgsd-<task>"``, after which ``brax.envs.get_environment("pgsd-arm")`` works (brax is an
optional dependency, so nothing registers at import; ``pgsd_jax.brax_env.register_all`` is the
deprecated name of the same call). Call it once before looking a task up by name.

With ``observation="features"`` a linear policy ``a = theta^T obs`` is exactly the PGSD policy;
:func:`linear_apg_networks` gives brax's APG trainer that policy class, starting from theta0
(:mod:`pgsd_jax.interop.brax_trainers` does the same for brax's PPO and ARS).
"""

from __future__ import annotations

import contextlib
import functools
import io

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from pgsd_jax.core.problem import Problem

OBSERVATIONS = ("features", "state")


@functools.cache
def brax_modules():
    """(brax.envs, brax.envs.base). brax imports MJX, which prints "Failed to import warp";
    swallow it as pgsd_jax.envs._mjx does."""
    with contextlib.redirect_stdout(io.StringIO()):
        # deferred import: brax is an optional dependency (the [peers] extra)
        import brax.envs as brax_envs
        from brax.envs import base
    return brax_envs, base


def _env_class():
    _, base = brax_modules()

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
            return state.replace(
                pipeline_state={"x": x, "t": t, "u_prev": action},
                obs=self._obs(s, t),
                reward=-cost,
                done=jnp.zeros_like(state.done),
                metrics={**state.metrics, "cost": cost},
                info=info,
            )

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
    """A brax Env of a built ``problem`` (:func:`pgsd_jax.experiments.tasks.brax_env` builds
    one from a task name)."""
    return env_class()(problem=problem, observation=observation)


class _Deterministic:
    """The action distribution of a deterministic policy: the action is the network output
    (exploration, if any, is the environment's own noise). What APG's inference calls."""

    param_size = None

    def sample(self, logits, key):
        return logits

    def mode(self, logits):
        return logits


def linear_apg_networks(theta0):
    """A network_factory for ``brax.training.agents.apg.train``: the policy a = theta^T obs,
    theta (k, m) starting at theta0 (no hidden layer, no tanh squashing)."""
    with contextlib.redirect_stdout(io.StringIO()):
        # deferred import: brax is an optional dependency (the [peers] extra)
        from brax.training import networks
        from brax.training.agents.apg import networks as apg_networks

    theta0 = jnp.asarray(theta0)

    def factory(observation_size, action_size, preprocess_observations_fn=None):
        if (observation_size, action_size) != theta0.shape:
            raise ValueError(
                f"theta0: expected shape ({observation_size}, {action_size}) "
                f"(observations, actions), got {tuple(theta0.shape)}"
            )
        policy = networks.FeedForwardNetwork(
            init=lambda key: {"theta": theta0},
            apply=lambda normalizer_params, params, obs: obs @ params["theta"],
        )
        return apg_networks.APGNetworks(
            policy_network=policy, parametric_action_distribution=_Deterministic()
        )

    return factory


def _device_put_replicated(x, devices):
    """jax.device_put_replicated as the JAX pmap migration guide replaces it: stack one copy per
    device along a new leading axis, sharded over the devices."""
    sharding = NamedSharding(Mesh(np.array(devices), ("i",)), PartitionSpec("i"))
    return jax.tree.map(
        lambda a: jax.device_put(jnp.stack([jnp.asarray(a)] * len(devices)), sharding), x
    )


@contextlib.contextmanager
def brax_jax_compat():
    """Run brax 0.14.2's trainers on jax 0.10: they call ``jax.device_put_replicated``, which
    jax 0.10 removed ("AttributeError: jax.device_put_replicated is deprecated; use
    jax.device_put instead"). Supplies the replacement while the block runs, then removes it."""
    added = "device_put_replicated" not in vars(jax)
    if added:
        jax.device_put_replicated = _device_put_replicated
    try:
        yield
    finally:
        if added:
            del jax.device_put_replicated
