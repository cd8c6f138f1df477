"""Deprecated alias of :mod:`pgsd_jax.interop.native` (moved in 0.2; removed in 0.3).
``native_model`` is now :func:`pgsd_jax.experiments.tasks.native_model`."""

from pgsd_jax._deprecated import moved

__getattr__ = moved(
    __name__,
    "pgsd_jax.interop.native",
    {"native_model": ("pgsd_jax.experiments.tasks", "native_model")},
)
