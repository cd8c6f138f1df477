"""Is opt.iterations = 4 converged enough for the jump? Native MuJoCo, same MJCF and targets.

    python scripts/quadruped_solver_check.py [N]

Replays N random jumps (start and u uniform over the config's ranges and u in [0, 0.12] m)
with the config's solver iterations and with 50 (line search 50) and prints how often the
outcome labels agree and the largest peak-pitch difference on jumps whose labels agree.
"""

from __future__ import annotations

import dataclasses
import sys

import numpy as np

import pgsd_jax.envs.quadruped as quadruped
from pgsd_jax.envs.quadruped.plots import replay_native


def main() -> None:
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 60
    cfg = quadruped.Config()
    fine = dataclasses.replace(cfg, iterations=50, ls_iterations=50)
    rng = np.random.default_rng(0)
    same, diffs = 0, []
    for _ in range(n):
        start = np.array([rng.uniform(*cfg.shift_range), rng.uniform(*cfg.speed_range)])
        u = rng.uniform(0.0, 0.12)
        _, a, pa = replay_native(cfg, start, u)
        _, b, pb = replay_native(fine, start, u)
        same += a == b
        if a == b and a != 2:
            diffs.append(abs(pa - pb))
    print(
        f"iterations {cfg.iterations}/{cfg.ls_iterations} vs 50/50 on {n} jumps: labels agree "
        f"on {same}; peak pitch differs by median {np.median(diffs):.2e}, max "
        f"{np.max(diffs):.2e} rad on the {len(diffs)} agreeing non-flipped jumps"
    )


if __name__ == "__main__":
    main()
