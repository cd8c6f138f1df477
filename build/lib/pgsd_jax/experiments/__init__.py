"""Experiments from configs: ``config`` (dataclasses, TOML, ``validate``), ``experiment`` (run a
config), ``tune``, ``sweep``/``store``/``sweep_report``, ``shard`` and ``runtime`` (devices),
``tasks`` (tasks by name), ``compare`` and ``benchmark``."""
