"""Step sizes for the exact and finite-difference learners on the quadruped jump.

    python scripts/quadruped_alpha_grid.py [SEEDS] [TRIALS]

Runs each of exact and finite_diff at alpha = 5e-5 and 5e-4 (configs/quadruped.toml had
1.5e-4, set by hand; `pgsd tune` now chooses 2.4e-5 and 3.4e-5 there) for SEEDS seeds (default 5)
x TRIALS trials (default 100) and prints the success rate
per block of 20 trials and the failures before the first climb per seed (nan: never).
"""

from __future__ import annotations

import dataclasses
import sys

import numpy as np

from pgsd_jax.envs.quadruped import report
from pgsd_jax.experiments import config, experiment


def main() -> None:
    seeds = int(sys.argv[1]) if len(sys.argv) > 1 else 5
    trials = int(sys.argv[2]) if len(sys.argv) > 2 else 100
    cfg = config.load(config.repo_root() / "configs" / "quadruped.toml")
    problem = experiment.build_problem(cfg)
    keys = experiment.seed_keys(dataclasses.replace(cfg, seeds=seeds))
    for name in ("exact", "finite_diff"):
        for alpha in (5e-5, 5e-4):
            method = dataclasses.replace(cfg.method[name], alpha=alpha)
            result, wall = experiment.learn(problem, method, keys, trials)
            outcome = np.asarray(result.info["outcome"])[~np.asarray(result.diverged)]
            blocks = [float(np.mean(outcome[:, i : i + 20] == 0)) for i in range(0, trials, 20)]
            first = report.method_summary(outcome)["first_climb"] if len(outcome) else []
            print(
                f"{name} alpha={alpha:g}: {int(result.diverged.sum())} diverged; success per 20 "
                f"trials {np.round(blocks, 2).tolist()}; failures to first climb {first}; "
                f"{wall:.0f} s",
                flush=True,
            )


if __name__ == "__main__":
    main()
