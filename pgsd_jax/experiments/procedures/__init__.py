"""Procedures on one experiment config: step sizes by a grid (``tune``), sign matrices
(``suggest_s``), estimators against the exact gradient (``compare``), systems that differ per
seed (``systems``)."""
