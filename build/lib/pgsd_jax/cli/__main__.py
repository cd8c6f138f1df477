"""``python -m pgsd_jax.cli``: the ``pgsd`` command."""

from pgsd_jax.cli import console

console()
