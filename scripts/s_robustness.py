"""Robustness of PGSD to S: learn with S variants (entries flipped, zeroed, added; one at a time
and k at a time) and plot the final cost against the number of wrong entries.

    python scripts/s_robustness.py [CONFIG] [--seeds 10] [--steps T] [--draws 5] [--out DIR]

Writes DIR/s_robustness.npz (final (V, seeds), diverged, S_stack, kind, n_wrong, entry) and
DIR/s_robustness.png. Works for any task config (the arm by default); method.pgsd's step size.
"""

from __future__ import annotations

import argparse
import time
import warnings
from pathlib import Path

import jax
import numpy as np

from pgsd_jax import files
from pgsd_jax.analysis import robustness
from pgsd_jax.analysis import theorem1 as analysis
from pgsd_jax.experiments import config, experiment
from pgsd_jax.learning import evaluation


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("config", nargs="?", default=str(config.default_config_path()))
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--steps", type=int, help="default: the config's")
    p.add_argument("--draws", type=int, default=5, help="random variants per number wrong")
    p.add_argument("--method", default="pgsd", help="the config's method to learn with")
    p.add_argument("--out", help="default: runs/<config name>_s_robustness")
    args = p.parse_args(argv)
    overrides = [f"seeds={args.seeds}"] + ([f"steps={args.steps}"] if args.steps else [])
    cfg = config.load(args.config, tuple(overrides))
    out = Path(args.out or f"runs/{Path(args.config).stem}_s_robustness")
    problem = experiment.build_problem(cfg)
    rows = analysis.cost_rows(problem)
    S_stack, kind, n_wrong, entry = robustness.s_variants(
        problem.S, rows, jax.random.PRNGKey(cfg.seed), args.draws
    )
    last = min(cfg.steps, experiment.eval_steps(cfg))
    estimator, optimizer = cfg.method[args.method].make()
    start = time.perf_counter()
    final, diverged = robustness.learn_with_each_s(
        problem, estimator, optimizer, experiment.seed_keys(cfg), S_stack, cfg.steps, last
    )
    theta0 = np.broadcast_to(problem.theta0, (cfg.seeds,) + problem.theta0.shape)
    pd_cost, _ = evaluation.evaluate(problem, theta0, experiment.seed_keys(cfg), last)
    files.save_npz(
        out / "s_robustness.npz",
        {
            "final": final,
            "diverged": diverged,
            "S_stack": S_stack,
            "kind": kind,
            "n_wrong": n_wrong,
            "entry": entry,
            "last": last,
            "steps": cfg.steps,
            "task": cfg.task,
            "n_cells": int(rows.sum() * problem.task.m),
            "pd_cost": float(np.mean(pd_cost)),
        },
    )
    robustness.plot(out)
    warnings.simplefilter("ignore", RuntimeWarning)  # all seeds of a variant diverged: NaN
    print(f"{len(kind)} variants x {cfg.seeds} seeds in {time.perf_counter() - start:.1f} s")
    base = final[0]
    print(f"task's S: final cost {np.nanmean(base):.3e}")
    for i in np.flatnonzero(kind != "random"):
        print(
            f"  {entry[i]:<16} ({kind[i]}): {np.nanmean(final[i]):.3e}, "
            f"{int(diverged[i].sum())} of {cfg.seeds} diverged"
        )
    for k in np.unique(n_wrong[kind == "random"]):
        sel = (kind == "random") & (n_wrong == k)
        print(
            f"  random, {k} wrong: median final cost {np.nanmedian(np.nanmean(final[sel], 1)):.3e}"
            f", diverged {diverged[sel].mean():.0%}"
        )
    print(f"wrote {out}/s_robustness.npz, s_robustness.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
