"""The tasks. Each is a module with a frozen ``Config`` dataclass and ``build(config) -> Problem``.

``load(name)`` imports one by name; ``names()`` lists them. Adding a task: write the module
(MJCF next to the Python that drives it) and add it to ``TASKS``.
"""

from __future__ import annotations

import importlib

TASKS = {
    "arm": "envs.arm",
    "car": "envs.car",
    "linear": "envs.linear",
    "quadruped": "envs.quadruped",
}


def names() -> list[str]:
    return sorted(TASKS)


def load(name: str):
    """The task module ``name``; ValueError listing the known tasks otherwise."""
    if name not in TASKS:
        raise ValueError(f"task: unknown task {name!r}; expected one of {names()}")
    return importlib.import_module(TASKS[name])
