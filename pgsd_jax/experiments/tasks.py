"""Tasks by name for the layers that work from configs: native models, brax environments and
each task's own figures, looked up through :func:`envs.load` (as brax's ``learner.py`` calls
``envs.get_environment``). Layers below take built Problems and models as arguments.
"""

from __future__ import annotations

import functools

from pgsd_jax import envs
from pgsd_jax.interop import brax as brax_lib
from pgsd_jax.interop.native import QPOS_QVEL


def native_model(task: str, env=None):
    """(mj_model, bridge) of the task ``task`` (a name from ``envs.names()``) under its env
    config ``env`` (default: the task's ``Config()``), for tasks whose native model depends on
    it. ValueError for a task with no native MuJoCo model."""
    module = envs.load(task)
    if not hasattr(module, "load_native"):
        raise ValueError(
            f"task: {task!r} has no native MuJoCo model (its module defines no load_native())"
        )
    env = module.Config() if env is None else env
    mj_model = module.load_native(env)
    bridge = module.native_bridge(env) if hasattr(module, "native_bridge") else QPOS_QVEL
    return mj_model, bridge


def xla_flags(task: str, env) -> tuple[str, ...]:
    """XLA flags the task asks for on this [env] (its module's optional ``xla_flags(env)``;
    e.g. the MJCF task on a deep kinematic tree), to be set before JAX starts."""
    hook = getattr(envs.load(task), "xla_flags", None)
    return tuple(hook(env)) if hook is not None else ()


def default_problem(task: str):
    """The Problem of ``task`` under its default config."""
    module = envs.load(task)
    return module.build(module.Config())


def brax_env(task: str = "arm", observation: str = "features"):
    """A brax Env of ``task`` under its default config (see :mod:`pgsd_jax.interop.brax.env`)."""
    return brax_lib.make_env(default_problem(task), observation)


def register_brax() -> list[str]:
    """Register every task of ``envs.names()`` with brax as ``"pgsd-<task>"`` (each built on
    first use); returns the names. Afterwards ``brax.envs.get_environment("pgsd-arm")`` works."""
    registry, _ = brax_lib.brax_envs()
    names = []
    for name in envs.names():
        registry.register_environment(f"pgsd-{name}", functools.partial(brax_env, name))
        names.append(f"pgsd-{name}")
    return names


def display_name(cfg) -> str:
    """The task's name for titles: its module's ``display_name(env_config)`` where it has one
    (the MJCF task: the model's file name, "ant" rather than "mjcf"), else the task name."""
    hook = getattr(envs.load(cfg.task), "display_name", None)
    return hook(cfg.env) if hook is not None else cfg.task


def position_units(task: str) -> str | None:
    """The units of the task's 2-D positions (its module's ``POSITION_UNITS``), if it says."""
    return getattr(envs.load(task), "POSITION_UNITS", None)


def figures(cfg, out) -> bool:
    """Run the task's own ``figures(out, cfg)`` hook on a finished run, where it has one;
    returns whether it did."""
    hook = getattr(envs.load(cfg.task), "figures", None)
    if hook is None:
        return False
    hook(out, cfg)
    return True
