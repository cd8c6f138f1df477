"""``pgsd compare`` from a config: build the problem, run the analysis of
:mod:`pgsd_jax.analysis.gradient_error`, write ``compare.npz`` / ``compare.md``. (``pgsd suggest-s``
is :mod:`pgsd_jax.experiments.procedures.suggest_s`.)
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pgsd_jax import estimators, files
from pgsd_jax.analysis import compare_report, gradient_error, theorem1
from pgsd_jax.experiments import experiment
from pgsd_jax.experiments.config import ExperimentConfig


def make_estimators(cfg: ExperimentConfig, names=None) -> dict:
    """Estimator values by name: ``names`` (default every registered one), built with the
    config's [method.NAME] options where it has them, defaults otherwise."""
    names = list(names) if names else estimators.names()
    out = {}
    for name in names:
        options = cfg.method[name].options if name in cfg.method else {}
        out[name] = estimators.make(name, **options)
    return out


def run_compare(
    cfg: ExperimentConfig, learner: str, names, every, out: str | Path, progress_fn=None
) -> dict:
    """Learn with ``learner``, capture, measure and analyse; write out/compare.npz. Returns the
    arrays. every: analyse a window every so many updates (None: about 100 windows per seed).
    ``progress_fn(stage, seconds)``: see :func:`pgsd_jax.analysis.gradient_error.compare`."""
    problem = experiment.build_problem(cfg)
    theorem1.check_s_rows(problem.S, theorem1.cost_rows(problem))
    if learner not in cfg.method:
        raise ValueError(
            f"--learner: no [method.{learner}] section in the config; "
            f"expected one of {sorted(cfg.method)}"
        )
    n_updates = cfg.steps // problem.H
    every = max(1, n_updates // 100) if every is None else every
    if every < 1 or every > n_updates:
        raise ValueError(f"--every: expected 1..{n_updates} updates, got {every}")
    ests = make_estimators(cfg, names)
    estimator, optimizer = cfg.method[learner].make()
    keys = experiment.seed_keys(cfg)
    arrays = gradient_error.compare(
        problem, estimator, optimizer, ests, keys, n_updates, every, progress_fn
    )
    arrays["learner"] = np.array(learner)
    files.save_npz(Path(out) / "compare.npz", arrays)
    return arrays


def write_report(arrays: dict, out: str | Path, header: str = "") -> str:
    """Write out/compare.md (the tables of :func:`pgsd_jax.analysis.compare_report.report`); returns
    its text."""
    text = compare_report.report(arrays, header)
    files.write_atomic(Path(out) / "compare.md", text.encode())
    return text
