"""The tasks, by name. A task is a module (or any object) with a frozen ``Config`` dataclass and
``build(config) -> pgsd_jax.Problem``; optionally ``figures(out_dir, experiment_config)`` (its
own plots from a finished run), ``benchmark_scores(experiment_config, problem, thetas, hists)`` (a
benchmark's own score of the final policies, thetas {method: (seeds, k, m)}, and of the
learning curve, hists {method: (seeds, updates, k, m)} where the run logged it, as (file name,
JSON data) written beside results.npz, or None), ``load_native(config)`` and
``native_bridge(config)`` (native MuJoCo; see :mod:`pgsd_jax.interop.native`).

    envs.names()                      # ['arm', 'car', 'linear', 'quadruped', ...]
    envs.load("arm")                  # the module pgsd_jax.envs.arm
    envs.register("mine", my_module)  # or a dotted path: envs.register("mine", "pkg.task")

Only the experiments layer (configs, sweeps, the CLI) looks tasks up by name; a task itself takes
what it needs as arguments.
"""

from __future__ import annotations

import importlib
from types import ModuleType

_BUILT_IN = {
    "arm": "pgsd_jax.envs.arm",
    "car": "pgsd_jax.envs.car",
    "gym_inverted_double_pendulum": "pgsd_jax.envs.gym.double_pendulum",
    "gym_inverted_pendulum": "pgsd_jax.envs.gym.pendulum",
    "gym_reacher": "pgsd_jax.envs.gym.reacher",
    "linear": "pgsd_jax.envs.linear",
    "mjcf": "pgsd_jax.envs.mjcf",
    "playground": "pgsd_jax.envs.playground",
    "quadruped": "pgsd_jax.envs.quadruped",
}
_added: dict[str, ModuleType | str] = {}


def register(name: str, module: ModuleType | str, *, replace: bool = False) -> None:
    """Make the task ``module`` (a module object or its dotted import path) available as
    ``name`` in configs (``task = "name"``). ValueError if the name is taken (a built-in one
    always; one registered before unless ``replace``) or the module lacks ``Config``/``build``
    (checked now for a module object, on first :func:`load` for a dotted path)."""
    if not isinstance(name, str) or not name.isidentifier():
        raise ValueError(f"envs.register: expected an identifier-like task name, got {name!r}")
    if name in _BUILT_IN or (name in _added and not replace):
        raise ValueError(
            f"envs.register: task {name!r} is already registered"
            + ("" if name in _BUILT_IN else "; pass replace=True to replace it")
        )
    if not isinstance(module, str):
        _check_task(name, module)
    _added[name] = module


def names() -> list[str]:
    """The registered task names."""
    return sorted({**_BUILT_IN, **_added})


def load(name: str):
    """The task module ``name``; ValueError listing the known tasks otherwise."""
    where = _added.get(name, _BUILT_IN.get(name))
    if where is None:
        raise ValueError(f"task: unknown task {name!r}; expected one of {names()}")
    module = importlib.import_module(where) if isinstance(where, str) else where
    _check_task(name, module)
    return module


def _check_task(name: str, module) -> None:
    missing = [attr for attr in ("Config", "build") if not hasattr(module, attr)]
    if missing:
        raise ValueError(f"task {name!r}: the task module has no {' or '.join(missing)}")
