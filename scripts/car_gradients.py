"""How finite and how noisy the exact gradient through the car's contacts is, next to PGSD's.

    python scripts/car_gradients.py [--seeds 10] [--windows 8] [--draws 8] [--set KEY=VALUE]

Along runs of the PD controller (theta0) of configs/car.toml, at windows spaced 100 steps
apart, K control-noise draws per window: fraction of finite exact gradients, relative noise
||std|| / ||mean|| of each estimator, cosine between their means, and the exact gradient's
error against central differences of the window cost (see envs/car/gradients.py). Prints
medians with 95% CIs over windows and seeds.
"""

from __future__ import annotations

import argparse

import jax
import numpy as np

from pgsd_jax import files, stats
from pgsd_jax.envs.car import gradients
from pgsd_jax.experiments import config, experiment


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--windows", type=int, default=8)
    parser.add_argument("--draws", type=int, default=8)
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--save", help="also write the raw per-window numbers to this .npz")
    args = parser.parse_args()
    cfg = config.load(config.repo_root() / "configs" / "car.toml", tuple(args.set))
    problem = experiment.build_problem(cfg)
    keys = jax.random.split(jax.random.PRNGKey(cfg.seed), args.seeds)
    r = gradients.measure(problem, problem.theta0, keys, args.windows, 100, args.draws)
    if args.save:
        files.save_npz(args.save, r._asdict())
    n = r.finite.size
    print(f"{args.seeds} seeds x {args.windows} windows (H = {problem.H}) x {args.draws} draws")
    print(f"exact gradient finite: {r.finite.mean():.4f} of {n * args.draws} windows x draws")
    for name, x in (
        ("relative noise, exact", r.rel_noise_exact),
        ("relative noise, PGSD", r.rel_noise_pgsd),
        ("cosine(exact, PGSD) of the means", r.cosine),
        ("exact vs central differences (h = 1e-2), relative error", r.fd_error),
        ("|g| exact", r.norm_exact),
        ("|g| PGSD", r.norm_pgsd),
    ):
        x = np.asarray(x, np.float64).ravel()
        x = x[np.isfinite(x)]
        mean, lo, hi = stats.mean_ci_floats(x)
        print(
            f"{name:>55}: median {np.median(x):9.3g}  mean {mean:9.3g} (95% CI {lo:.3g}..{hi:.3g})"
            f"  [{np.quantile(x, 0.1):.3g} .. {np.quantile(x, 0.9):.3g}] 10-90%"
        )


if __name__ == "__main__":
    main()
