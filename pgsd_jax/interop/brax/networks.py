"""Network factories for brax's trainers: the PGSD policy class a = theta^T phi, from theta0.

    APG           a = theta^T phi, theta (k, m) from theta0; deterministic (no hidden layer, no
                  tanh; exploration is the environment's own noise)
    ARS           brax's own linear policy a = theta^T phi (``ars.networks``), whose init is
                  zeros; here the same apply with init theta0
    PPO "linear"  a ~ N(theta^T phi, diag(exp(log_std))^2): theta (k, m) from theta0, log_std
                  (m,) from log(init_std); brax's "normal" distribution (no tanh); the critic is
                  brax's value MLP (``value_hidden`` layers)
    PPO "mlp"     brax's default ``make_ppo_networks`` (policy 32 x 4 swish, tanh-squashed
                  Gaussian, so |a| < 1; critic 256 x 5): it cannot start at theta0
    PPO "mlp_normal"  the same MLP with brax's other distribution option
                  (``distribution_type="normal"``, ``noise_std_type="log"``): unbounded actions

Every factory checks that theta0 (k, m) maps the env's observations to its actions.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from pgsd_jax.interop.brax.compat import brax_training

PPO_POLICIES = ("linear", "mlp", "mlp_normal")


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


class _Deterministic:
    """The action distribution of a deterministic policy: the action is the network output
    (exploration, if any, is the environment's own noise). What APG's inference calls."""

    param_size = None

    def sample(self, logits, key):
        return logits

    def mode(self, logits):
        return logits


def linear_apg_networks(theta0) -> Callable:
    """A network_factory for ``brax.training.agents.apg.train``: the policy a = theta^T obs,
    theta (k, m) starting at theta0. Policy params: {"theta": (k, m)}."""
    b = brax_training()
    theta0 = jnp.asarray(theta0)

    def factory(observation_size, action_size, preprocess_observations_fn=None):
        _check_theta0(theta0, observation_size, action_size)
        policy = b.networks.FeedForwardNetwork(
            init=lambda key: {"theta": theta0},
            apply=lambda normalizer_params, params, obs: obs @ params["theta"],
        )
        return b.apg_networks.APGNetworks(
            policy_network=policy, parametric_action_distribution=_Deterministic()
        )

    return factory


def linear_ppo_networks(
    theta0, init_std: float = 0.1, value_hidden: Sequence[int] = (256,) * 5
) -> Callable:
    """A network_factory for ``brax.training.agents.ppo.train``: the policy
    a ~ N(theta^T obs, diag(exp(log_std))^2), theta (k, m) from theta0, log_std (m,) from
    log(init_std), no squashing; the critic is brax's value MLP with ``value_hidden`` layers.
    Policy params: {"theta": (k, m), "log_std": (m,)}."""
    b = brax_training()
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

        policy = b.networks.FeedForwardNetwork(
            init=lambda key: {"theta": theta0, "log_std": log_std0}, apply=apply
        )
        value = b.networks.make_value_network(
            observation_size,
            preprocess_observations_fn=pre,
            hidden_layer_sizes=tuple(value_hidden),
            activation=jax.nn.swish,  # make_ppo_networks' default
        )
        return b.ppo_networks.PPONetworks(
            policy_network=policy,
            value_network=value,
            parametric_action_distribution=b.distribution.NormalDistribution(action_size),
        )

    return factory


def ppo_networks(
    policy: str, theta0, init_std: float = 0.1, value_hidden: Sequence[int] = (256,) * 5
) -> Callable:
    """The PPO network_factory of ``policy`` (one of :data:`PPO_POLICIES`, module docstring);
    theta0 (k, m), init_std and value_hidden are the linear policy's."""
    if policy not in PPO_POLICIES:
        raise ValueError(f"policy: expected one of {PPO_POLICIES}, got {policy!r}")
    if policy == "linear":
        return linear_ppo_networks(theta0, init_std, value_hidden)
    make = brax_training().ppo_networks.make_ppo_networks
    if policy == "mlp":
        return make
    return functools.partial(make, distribution_type="normal", noise_std_type="log")


def linear_ars_network(theta0) -> Callable:
    """A network_factory for ``brax.training.agents.ars.train``: brax's ARS linear policy
    a = theta^T obs (``ars.networks.make_policy_network``'s apply) with init theta0 instead of
    zeros. Policy params: theta (k, m)."""
    b = brax_training()
    theta0 = jnp.asarray(theta0, jnp.float32)

    def factory(observation_size, action_size, preprocess_observations_fn=None):
        observation_size = _check_theta0(theta0, observation_size, action_size)
        net = b.ars_networks.make_policy_network(
            observation_size, action_size, preprocess_observations_fn or (lambda obs, _: obs)
        )
        return b.networks.FeedForwardNetwork(init=lambda key: theta0, apply=net.apply)

    return factory
