"""brax as an optional dependency: its modules imported on first use (quietly), and the one
jax 0.10 function its trainers still call.

brax 0.14.2's trainers call ``jax.device_put_replicated(x, devices)``, which jax 0.10 removed.
The JAX pmap migration guide's replacement stacks one copy per device along a new leading axis,
sharded over the devices:

    device_put_replicated(x, devices) = device_put(stack([x] * D), NamedSharding(mesh, P("i")))

:func:`brax_jax_compat` supplies it while a trainer runs and removes it afterwards.

It also steadies brax's ``acting.Evaluator``. Its jitted episode unroll compiled twice per run
on jax 0.10: the first evaluation's policy params (sliced from the freshly replicated state)
and eval state (from a jitted reset) are uncommitted, the running count is weakly typed, and
every later evaluation gets committed, strongly typed arrays from the trainer, a new cache key
(measured here: 2 s of tracing and 8 s of compiling a second time per PPO run on Playground's
CartpoleBalance). While the block runs, each evaluation first puts the params and the eval
state on the first local device with their weak types stripped, as brax's own
``_strip_weak_type`` does; the values, and so the evaluation, are unchanged. Importing brax
imports MJX, which prints "Failed to import warp" with a plain print; the imports here swallow
it, as ``pgsd_jax.envs._mjx`` does.
"""

from __future__ import annotations

import contextlib
import functools
import io
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec


@functools.cache
def brax_envs():
    """(brax.envs, brax.envs.base): the Env interface and brax's environment registry."""
    with contextlib.redirect_stdout(io.StringIO()):
        # deferred import: brax is an optional dependency (the [peers] extra)
        import brax.envs as envs
        from brax.envs import base
    return envs, base


@functools.cache
def brax_training() -> SimpleNamespace:
    """brax's training modules: ``wrap`` and ``Wrapper`` (its training wrappers), ``acting``
    (the Evaluator), ``networks``, ``distribution``, and per trainer its ``train`` module and
    ``networks`` module (``apg``, ``apg_networks``, ``ars``, ``ars_networks``, ``ppo``,
    ``ppo_networks``)."""
    with contextlib.redirect_stdout(io.StringIO()):
        # deferred import: brax is an optional dependency (the [peers] extra)
        from brax.envs import training as env_training
        from brax.envs.base import Wrapper

        # deferred import: as above (brax's evaluator, networks and distributions)
        from brax.training import acting, distribution, networks

        # deferred import: as above (brax's APG trainer and its networks)
        from brax.training.agents.apg import networks as apg_networks
        from brax.training.agents.apg import train as apg

        # deferred import: as above (brax's ARS trainer and its linear policy)
        from brax.training.agents.ars import networks as ars_networks
        from brax.training.agents.ars import train as ars

        # deferred import: as above (brax's PPO trainer and its networks)
        from brax.training.agents.ppo import networks as ppo_networks
        from brax.training.agents.ppo import train as ppo
    return SimpleNamespace(
        wrap=env_training.wrap,
        Wrapper=Wrapper,
        acting=acting,
        distribution=distribution,
        networks=networks,
        apg=apg,
        apg_networks=apg_networks,
        ars=ars,
        ars_networks=ars_networks,
        ppo=ppo,
        ppo_networks=ppo_networks,
    )


def _device_put_replicated(x, devices):
    """jax.device_put_replicated as the JAX pmap migration guide replaces it (module
    docstring): each leaf (...) -> (D, ...), sharded over the D devices."""
    sharding = NamedSharding(Mesh(np.array(devices), ("i",)), PartitionSpec("i"))
    return jax.tree.map(
        lambda a: jax.device_put(jnp.stack([jnp.asarray(a)] * len(devices)), sharding), x
    )


def _committed(tree):
    """Every leaf of ``tree`` on the first local device, committed, its weak type stripped."""
    device = jax.local_devices()[0]

    def put(leaf):
        leaf = jnp.asarray(leaf)
        return jax.device_put(jnp.astype(leaf, leaf.dtype), device)

    return jax.tree.map(put, tree)


def _steady(run_evaluation):
    """brax's ``Evaluator.run_evaluation`` with its inputs committed alike at every call (module
    docstring), so that its jitted unroll compiles once."""

    @functools.wraps(run_evaluation)
    def run(self, policy_params, *args, **kwargs):
        self._eval_state_to_donate = _committed(self._eval_state_to_donate)
        return run_evaluation(self, _committed(policy_params), *args, **kwargs)

    return run


@contextlib.contextmanager
def brax_jax_compat():
    """Run brax 0.14.2's trainers on jax 0.10: they call ``jax.device_put_replicated``, which
    jax 0.10 removed ("AttributeError: jax.device_put_replicated is deprecated; use
    jax.device_put instead"), and their Evaluator compiles its unroll twice (module docstring).
    Supplies the replacement and steadies the Evaluator while the block runs, then restores
    both."""
    added = "device_put_replicated" not in vars(jax)
    if added:
        jax.device_put_replicated = _device_put_replicated
    evaluator = brax_training().acting.Evaluator
    run_evaluation = evaluator.run_evaluation
    evaluator.run_evaluation = _steady(run_evaluation)
    try:
        yield
    finally:
        evaluator.run_evaluation = run_evaluation
        if added:
            del jax.device_put_replicated
