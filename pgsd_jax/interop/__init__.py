"""PGSD outside the jitted learner: logged traces (``trace_api``), an ask/tell loop for your own
system (``asktell``), native MuJoCo C (``native``), Gymnasium (``gym_adapter``) and brax
(``brax``: its Env, networks and trainers; brax and Gymnasium are the optional ``[peers]`` extra,
imported on use).
"""

from pgsd_jax.interop.asktell import AskTell
from pgsd_jax.interop.trace_api import TraceUpdater, Update

__all__ = ["AskTell", "TraceUpdater", "Update"]
