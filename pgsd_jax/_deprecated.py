"""Aliases of module paths that moved in 0.2 (the layered layout), kept for one release.

Each old module (``pgsd_jax/learn.py``, ...) is a stub whose module ``__getattr__`` comes from
:func:`moved`: the first use of a name warns (DeprecationWarning, naming the new path) and
forwards to the new module, imported only then. The stubs go in 0.3.
"""

from __future__ import annotations

import importlib
import warnings


def moved(old: str, new: str, renamed: dict[str, tuple[str, str]] | None = None):
    """A module ``__getattr__`` for the stub ``old`` forwarding to module ``new``; ``renamed``:
    name -> (module, name) for names that moved elsewhere."""
    renamed = renamed or {}

    def __getattr__(name: str):
        if name.startswith("__"):
            raise AttributeError(name)
        module, attr = renamed.get(name, (new, name))
        warnings.warn(
            f"{old}.{name} moved to {module}.{attr}; the old path goes in pgsd-jax 0.3",
            DeprecationWarning,
            stacklevel=2,
        )
        return getattr(importlib.import_module(module), attr)

    return __getattr__
