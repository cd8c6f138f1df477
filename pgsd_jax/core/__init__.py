"""What a task is and how it runs: costs, the linear policy, Task/Problem, the rollout."""

from pgsd_jax.core.costs import Cost
from pgsd_jax.core.policy import linear_policy, pd_theta
from pgsd_jax.core.problem import Problem, Task, make_problem
from pgsd_jax.core.rollout import Trace, replay, replay_cost, rollout, sample_noise, trace_costs

__all__ = [
    "Cost",
    "Problem",
    "Task",
    "Trace",
    "linear_policy",
    "make_problem",
    "pd_theta",
    "replay",
    "replay_cost",
    "rollout",
    "sample_noise",
    "trace_costs",
]
