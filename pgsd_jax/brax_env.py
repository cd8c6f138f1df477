"""Deprecated alias of :mod:`pgsd_jax.interop.brax_env` (moved in 0.2; removed in 0.3).
``register_all`` is now :func:`pgsd_jax.experiments.tasks.register_brax`."""

from pgsd_jax._deprecated import moved

__getattr__ = moved(
    __name__,
    "pgsd_jax.interop.brax_env",
    {"register_all": ("pgsd_jax.experiments.tasks", "register_brax")},
)
