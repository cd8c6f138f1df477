"""Procedures on one experiment config: step sizes by a grid (``tune``), sign matrices
(``suggest_s``), estimators against the exact gradient (``compare``), Theorem 1's second half
(``theorem1``), PGSD with wrong signs (``s_robustness``), systems that differ per seed
(``systems``), native MuJoCo against the jitted learner (``native_vs_mjx``)."""
