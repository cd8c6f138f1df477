"""pgsd-jax: policy search with the signed derivative (Kolter & Ng, RSS 2009) on MJX.

Where things are:
    estimators/pgsd.py   Algorithm 1 (the PGSD estimator), a page of code
    estimators/exact.py  the exact model-based gradient (forward mode through the simulator)
    learn.py             the online learner (one jitted scan, vmapped over seeds)
    problem.py           Task (pure functions) and Problem (task + S, H, cost, theta0, mask)
    costs.py, policy.py, rollout.py, stats.py, plot.py, config.py, experiment.py, cli.py
"""

from pgsd_jax.costs import Cost
from pgsd_jax.estimators import Estimator
from pgsd_jax.estimators import make as make_estimator
from pgsd_jax.estimators.exact import exact_gradient
from pgsd_jax.estimators.pgsd import pgsd_gradient, policy_gradient, signed_control_gradients
from pgsd_jax.learn import make_learner
from pgsd_jax.problem import Problem, Task, make_problem
from pgsd_jax.rollout import Trace, replay, rollout

__all__ = [
    "Cost",
    "Estimator",
    "Problem",
    "Task",
    "Trace",
    "exact_gradient",
    "make_estimator",
    "make_learner",
    "make_problem",
    "pgsd_gradient",
    "policy_gradient",
    "replay",
    "rollout",
    "signed_control_gradients",
]
