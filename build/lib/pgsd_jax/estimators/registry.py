"""Estimators by name: the built-in ones and those added with :func:`register`.

    register("my_estimator", factory)     # factory(**options) -> Estimator
    make("my_estimator", sigma=0.1)       # options checked against the factory's signature
    names()                               # every registered name, sorted

Configs name estimators (``methods = ["pgsd", "my_estimator"]``), so a registered estimator
runs in ``pgsd run``, sweeps, ``pgsd compare`` and ``pgsd tune`` like a built-in one.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable

from pgsd_jax.estimators import exact, finite_diff, model, pgsd, reinforce
from pgsd_jax.estimators.base import Estimator

_BUILT_IN: dict[str, Callable[..., Estimator]] = {
    "pgsd": pgsd.pgsd,
    "exact": exact.exact,
    "model": model.model,
    "reinforce": reinforce.reinforce,
    "reinforce_noreset": reinforce.reinforce_noreset,
    "finite_diff": finite_diff.finite_diff,
}
_added: dict[str, Callable[..., Estimator]] = {}


def register(name: str, factory: Callable[..., Estimator], *, replace: bool = False) -> None:
    """Make ``factory(**options) -> Estimator`` available as ``name``.

    ValueError if ``name`` is not a non-empty string, ``factory`` is not callable, or ``name``
    is taken (a built-in name always; one added earlier unless ``replace``)."""
    if not isinstance(name, str) or not name.isidentifier():
        raise ValueError(f"register: expected an identifier-like estimator name, got {name!r}")
    if not callable(factory):
        raise ValueError(f"register: expected a callable factory for {name!r}, got {factory!r}")
    if name in _BUILT_IN or (name in _added and not replace):
        raise ValueError(
            f"register: estimator {name!r} is already registered"
            + ("" if name in _BUILT_IN else "; pass replace=True to replace it")
        )
    _added[name] = factory


def _registry() -> dict[str, Callable[..., Estimator]]:
    return {**_BUILT_IN, **_added}


def factory(name: str) -> Callable[..., Estimator]:
    """The factory registered as ``name``; ValueError on unknown names."""
    registry = _registry()
    if name not in registry:
        raise ValueError(f"method: unknown estimator {name!r}; expected one of {names()}")
    return registry[name]


def names() -> list[str]:
    """The registered estimator names."""
    return sorted(_registry())


def make(name: str, **options) -> Estimator:
    """Build the estimator ``name`` with its options; ValueError on unknown names or options."""
    build = factory(name)
    allowed = list(inspect.signature(build).parameters)
    unknown = sorted(set(options) - set(allowed))
    if unknown:
        raise ValueError(
            f"method.{name}: unknown option(s) {unknown}; {name} takes {allowed or 'no options'}"
        )
    return build(**options)
