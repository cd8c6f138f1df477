"""Signed vs exact gradients: Theorem 1's decomposition (``theorem1``), estimators compared on
the same windows (``compare``), robustness to S (``robustness``); and results compared across
tasks and seeds (``aggregate``: IQM, probability of improvement, performance profiles, with
rliable)."""
