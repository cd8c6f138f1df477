"""Experiments from configs: ``config`` (dataclasses, TOML, validation), ``experiment`` (one run
of a config), ``results`` (the results.npz schema), ``provenance`` (where a number came from),
``runtime`` (devices, the compilation cache), ``tasks`` (tasks by name); ``procedures/`` (tune,
suggest-S, compare, varied systems), ``sweeps/`` (grids of runs, the store, tables) and
``bench`` (throughput)."""
