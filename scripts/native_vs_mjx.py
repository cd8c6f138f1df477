"""PGSD on native MuJoCo C (trace API, ask/tell) against the MJX learner: same seeds, same noise.

    python scripts/native_vs_mjx.py [CONFIG] [--seeds N] [--steps T] [--out DIR] [--bin B]

Default: configs/arm.toml's PGSD (20 seeds, 2000 steps); `configs/car.toml` runs the car
(10 seeds, 3000 control steps, native MuJoCo stepping car.xml twice per control step).
Writes DIR/results.npz (mjx_* and native_* arrays as `pgsd run` lays them out), DIR/summary.json
and DIR/curves.png, and prints whether each curve's mean lies inside the other's 95% CI in every
bin.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from pgsd_jax import files, stats
from pgsd_jax.experiments import config, experiment
from pgsd_jax.experiments.tasks import native_model
from pgsd_jax.interop.native import run_native_seeds
from pgsd_jax.plotting import curves as plot


def compare(results: dict, bin: int) -> dict:
    """Bin-by-bin CI check and per-seed agreement of the two curves (from saved arrays)."""
    a, b = results["mjx_cost"].astype(np.float64), results["native_cost"].astype(np.float64)
    out = {}
    for name, x, y in (("native_in_mjx_ci", b, a), ("mjx_in_native_ci", a, b)):
        inside = stats.inside_ci(x, y, bin)
        out[name] = f"{int(inside.sum())}/{inside.size} bins"
    rel = np.abs(a - b) / np.maximum(np.abs(a), 1e-12)
    out["max_rel_diff_per_step"] = float(np.nanmax(rel))
    out["median_rel_diff_per_step"] = float(np.nanmedian(rel))
    out["max_abs_diff_theta"] = float(np.abs(results["mjx_theta"] - results["native_theta"]).max())
    last = min(500, a.shape[1])
    for name, x in (("mjx", a), ("native", b)):
        m, lo, hi = stats.mean_ci(x[:, -last:].mean(axis=1))
        out[f"{name}_last{last}_mean_cost"] = [float(m), float(lo), float(hi)]
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("config", nargs="?", default=str(config.default_config_path()))
    p.add_argument("--seeds", type=int)
    p.add_argument("--steps", type=int)
    p.add_argument("--out", default="runs/native_vs_mjx")
    p.add_argument("--bin", type=int, default=100, help="steps per bin of the CI check")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override")
    args = p.parse_args(argv)
    overrides = ['methods=["pgsd"]', *args.set]
    overrides += [f"{k}={getattr(args, k)}" for k in ("seeds", "steps") if getattr(args, k)]
    cfg = config.load(args.config, tuple(overrides))
    problem = experiment.build_problem(cfg)
    keys = experiment.seed_keys(cfg)
    method = cfg.method["pgsd"]
    n_updates = cfg.steps // problem.H

    mjx, mjx_wall = experiment.learn(problem, method, keys, cfg.steps)
    _, optimizer = method.make()
    native = run_native_seeds(problem, native_model(cfg.task, cfg.env), keys, n_updates, optimizer)
    results = {
        "mjx_cost": mjx.cost,
        "mjx_theta": mjx.theta,
        "mjx_diverged": mjx.diverged,
        "native_cost": native["cost"],
        "native_theta": native["theta"],
        "native_diverged": native["diverged"],
        "native_seconds": native["seconds"],
    }
    out = Path(args.out)
    files.save_npz(out / "results.npz", results)
    summary = compare(results, args.bin)
    summary.update(
        task=cfg.task,
        seeds=cfg.seeds,
        steps=cfg.steps,
        alpha=method.alpha,
        mjx_wall_s_compile_included=round(mjx_wall, 2),
        native_wall_s_all_seeds=round(float(native["seconds"].sum()), 2),
        diverged={"mjx": int(mjx.diverged.sum()), "native": int(native["diverged"].sum())},
    )
    files.save_json(out / "summary.json", summary)
    plot.curves(
        out,
        ["mjx", "native"],
        title=f"{cfg.task}: PGSD on MJX vs native MuJoCo, 95% CI over {cfg.seeds} seeds",
        bin=args.bin,
    )
    for k, v in summary.items():
        print(f"{k}: {v}")
    print(f"wrote {out}/results.npz, summary.json, curves.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
