"""Signed vs exact gradients: Theorem 1's decomposition (``theorem1``), estimators compared on
the same windows (``compare``), robustness to S (``robustness``)."""
