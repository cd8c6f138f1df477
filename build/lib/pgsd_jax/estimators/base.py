"""Policy-gradient estimators, interchangeable behind one signature (in the spirit of optax).

An :class:`Estimator` is a value: a name, a pure ``gradient`` function and two numbers that say
how it interacts with the system. Every estimator maps one executed window to a gradient of the
same scale as Algorithm 1's update, ``theta <- theta - alpha * g``:

    g = estimator.gradient(problem, theta, trace, key)        # (k, m)

``sigma`` is the parameter noise of the policy the system executes (only REINFORCE without
resets needs a noisy executed policy); ``replays`` counts the extra H-step windows it simulates
per update (resets, replays, perturbations), so the cost of an update in simulator steps is
``(1 + replays) * H`` (forward-mode tangents carried along a pass are not counted as steps).
``replays`` may also be a function of the problem (coordinate-wise finite differences replay
2 k m windows); :func:`steps_per_update` reads either.

Find PGSD in :mod:`pgsd_jax.estimators.pgsd`; the model-based gradient in
:mod:`pgsd_jax.estimators.exact`; the likelihood-ratio baselines in
:mod:`pgsd_jax.estimators.reinforce`; finite differences in :mod:`pgsd_jax.estimators.finite_diff`.
New estimators are added with :func:`pgsd_jax.estimators.register`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax


class Estimator(NamedTuple):
    """gradient(problem, theta (k, m), trace, key) -> g (k, m).

    window (optional): (problem, theta, x0, t0, u_prev, key, steps, sigma) -> (trace, x_end, g),
    executing a window and estimating in one pass; the learner uses it when present (the exact
    estimator takes its Jacobians from the executed pass instead of replaying it). It must give
    the same trace as ``rollout`` with that key and the same g as ``gradient`` on that trace.
    """

    name: str
    gradient: Callable[..., jax.Array]
    sigma: float = 0.0
    replays: float | Callable[..., float] = 0.0
    window: Callable | None = None


def steps_per_update(estimator: Estimator, problem) -> float:
    """Simulator steps one update costs: (1 + replays) * H, resets and replays included."""
    replays = estimator.replays
    replays = replays(problem) if callable(replays) else replays
    return (1.0 + float(replays)) * problem.H
