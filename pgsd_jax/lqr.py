"""Deprecated alias of :mod:`pgsd_jax.learning.lqr` (moved in 0.2; removed in 0.3)."""

from pgsd_jax._deprecated import moved

__getattr__ = moved(__name__, "pgsd_jax.learning.lqr")
