"""pgsd-jax: policy search with the signed derivative (Kolter & Ng, RSS 2009) on MJX.

The library in layers, each importing only from those before it (``lint-imports`` checks it):

    _checks, stats, files, plotting/   field checks, Student-t CIs, atomic files, figures
    core/          costs, policies (linear, MLPs, flax), Task and Problem, the rollout and Trace
    estimators/    pgsd.py (Algorithm 1: start here), exact, reinforce, finite_diff; register()
    learning/      the online learner (one jitted scan, vmapped over seeds), LQR, controllers
    analysis/      Theorem 1, same-trace comparisons, suggest-S, robustness to S
    interop/       trace API and ask/tell for your own system, native MuJoCo, Gymnasium, brax
    envs           (top-level package) the tasks: arm, car, quadruped, linear; envs.register()
    experiments/   configs and validation, running, tuning, sweeps, the store, sharding
    cli/           the ``pgsd`` command (the only layer that prints)

The other top-level modules (``costs.py``, ``learn.py``, ...) are deprecated aliases of the 0.1
module paths (:mod:`pgsd_jax._deprecated`), removed in 0.3.
"""

from importlib import metadata as _metadata

from pgsd_jax.core import costs
from pgsd_jax.core.costs import Cost
from pgsd_jax.core.policy import Policy
from pgsd_jax.core.problem import Problem, Task, make_problem
from pgsd_jax.core.rollout import Trace, replay, rollout
from pgsd_jax.estimators import Estimator
from pgsd_jax.estimators import make as make_estimator
from pgsd_jax.estimators import register as register_estimator
from pgsd_jax.estimators.exact import exact_gradient
from pgsd_jax.estimators.pgsd import pgsd_gradient, policy_gradient, signed_control_gradients
from pgsd_jax.interop.asktell import AskTell
from pgsd_jax.interop.trace_api import TraceUpdater
from pgsd_jax.learning.learn import init_state, make_learner, update

try:
    __version__ = _metadata.version("pgsd-jax")
except _metadata.PackageNotFoundError:  # imported from a checkout that was never installed
    __version__ = "0+unknown"

__all__ = [
    "AskTell",
    "Cost",
    "Estimator",
    "Policy",
    "Problem",
    "Task",
    "Trace",
    "TraceUpdater",
    "__version__",
    "costs",
    "exact_gradient",
    "init_state",
    "make_estimator",
    "make_learner",
    "make_problem",
    "pgsd_gradient",
    "policy_gradient",
    "register_estimator",
    "replay",
    "rollout",
    "signed_control_gradients",
    "update",
]
