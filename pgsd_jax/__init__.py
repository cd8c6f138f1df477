"""pgsd-jax: policy search with the signed derivative (Kolter & Ng, RSS 2009) on MJX.

The public face, in optax's manner: the estimators are factories returning interchangeable
:class:`Estimator` values (``pgsd_jax.pgsd()``, ``pgsd_jax.exact(mode="auto")``,
``pgsd_jax.reinforce(sigma=0.1)``, ...; by name: ``pgsd_jax.estimators.make("pgsd")``, and
``pgsd_jax.estimators.register(name, factory)`` for your own); the learner is
``make_learner(estimator, optimizer, n_updates)`` with ``init``, ``advance`` and ``run``;
problems are ``make_problem(task, cost, ...)`` or a task's ``build(config)`` (``pgsd_jax.envs``).

The library in layers, each importing only from those before it (``lint-imports`` checks it):

    _checks, stats, files, plotting/   field checks, Student-t CIs, atomic files, figures
    core/          costs, policies (linear, MLPs, flax), Task and Problem, the rollout and Trace
    estimators/    pgsd.py (Algorithm 1: start here), exact, reinforce, finite_diff; register()
    learning/      the online learner (one jitted scan, vmapped over seeds), LQR, controllers
    analysis/      Theorem 1, same-trace comparisons, suggest-S, robustness to S
    interop/       trace API and ask/tell for your own system, native MuJoCo, Gymnasium, brax
    envs/          the tasks: arm, car, quadruped, linear, any MJCF; pgsd_jax.envs.register()
    experiments/   configs and validation, running, tuning, sweeps, the store, sharding
    cli/           the ``pgsd`` command (the only layer that prints)
"""

from importlib import metadata as _metadata

from pgsd_jax import estimators
from pgsd_jax.core import costs
from pgsd_jax.core.costs import Cost
from pgsd_jax.core.policy import Policy
from pgsd_jax.core.problem import Problem, Task, make_problem
from pgsd_jax.core.rollout import Trace, replay, rollout
from pgsd_jax.estimators import Estimator
from pgsd_jax.estimators.exact import exact
from pgsd_jax.estimators.finite_diff import finite_diff
from pgsd_jax.estimators.model import model
from pgsd_jax.estimators.pgsd import pgsd
from pgsd_jax.estimators.reinforce import reinforce, reinforce_noreset
from pgsd_jax.interop.asktell import AskTell
from pgsd_jax.interop.trace_api import TraceUpdater
from pgsd_jax.learning.learn import Learner, make_learner

try:
    __version__ = _metadata.version("pgsd-jax")
except _metadata.PackageNotFoundError:  # imported from a checkout that was never installed
    __version__ = "0+unknown"

__all__ = [
    "AskTell",
    "Cost",
    "Estimator",
    "Learner",
    "Policy",
    "Problem",
    "Task",
    "Trace",
    "TraceUpdater",
    "__version__",
    "costs",
    "estimators",
    "exact",
    "finite_diff",
    "make_learner",
    "make_problem",
    "model",
    "pgsd",
    "reinforce",
    "reinforce_noreset",
    "replay",
    "rollout",
]
