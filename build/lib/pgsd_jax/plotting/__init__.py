"""Figures from saved results (pyplot; no backend is chosen here: the CLI picks Agg unless
``MPLBACKEND`` is set)."""
