"""Policy-gradient estimators, interchangeable behind one signature (see :mod:`.base`).

estimators/pgsd.py         Algorithm 1: the signed derivative (start here)
estimators/exact.py        the model-based gradient, forward mode through the simulator
estimators/model.py        the same with an approximate model's Jacobians
estimators/reinforce.py    likelihood-ratio baselines, with and without resets
estimators/finite_diff.py  central differences with common random numbers
estimators/base.py         ``Estimator`` and ``steps_per_update``
estimators/registry.py     ``register``, ``make``, ``names``
"""

from pgsd_jax.estimators.base import Estimator, steps_per_update
from pgsd_jax.estimators.registry import factory, make, names, register

__all__ = ["Estimator", "factory", "make", "names", "register", "steps_per_update"]
