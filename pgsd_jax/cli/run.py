"""``pgsd run``: learn with each method of a config, write results and figures.

    pgsd run [CONFIG] [--seeds N] [--steps T] [--methods pgsd,exact] [--out DIR] [--set K=V]
             [--devices N] [--quiet]

Writes results.npz, meta.json, curves.png, trajectory.png (and the task's own figures) under
DIR (default runs/<config name>); prints one summary line per method.
"""

from __future__ import annotations

import time
from pathlib import Path

import jax
import numpy as np

from pgsd_jax import stats
from pgsd_jax.cli.common import (
    Progress,
    add_config_arguments,
    check_out_dir,
    err,
    resolve_config,
)
from pgsd_jax.experiments import experiment, tasks
from pgsd_jax.learning import shard
from pgsd_jax.plotting import curves


def add_parser(sub) -> None:
    p = sub.add_parser("run", help="learn with each method of a config; write results and plots")
    add_config_arguments(p)
    p.add_argument("--methods", help="comma-separated estimators, e.g. pgsd,exact")
    p.add_argument("--out", help="output directory (default: runs/<config name>)")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.add_argument(
        "--devices",
        type=int,
        help="shard the seeds over this many host devices (default: one per core, one when "
        "env.backend = native; 1: unsharded)",
    )
    p.set_defaults(handler=run)


def summary_lines(results: dict, methods, last: int) -> list[str]:
    """One line per method: mean cost over the last ``last`` steps with its 95% CI."""
    lines = []
    pd = results.get("pd_eval_cost")
    if pd is not None:
        lines.append(f"initial PD controller: mean one-step cost {np.mean(pd):.3e}")
    for name in methods:
        cost, diverged = stats.masked_cost(results, name)
        mean, lo, hi = stats.mean_ci_floats(cost[:, -last:].mean(axis=1))
        lines.append(
            f"{name}: mean cost over the last {last} steps {mean:.3e} (95% CI {lo:.3e}..{hi:.3e}); "
            f"{int(diverged.sum())} of {len(diverged)} seeds diverged"
        )
    return lines


def diverged_lines(results: dict, cfg) -> list[str]:
    """One line per method with diverged seeds: which, and at which step."""
    lines = []
    for name in cfg.methods:
        bad = np.flatnonzero(results[f"{name}_diverged"]).tolist()
        if bad:
            steps = np.asarray(results[f"{name}_diverged_step"])[bad].tolist()
            lines.append(
                f"[{cfg.task}] {name}: {len(bad)} of {cfg.seeds} seeds diverged: seeds {bad} at "
                f"steps {steps}; they are left out of means and plots"
            )
    return lines


def run_mesh(devices: int | None):
    """The seed mesh of ``pgsd run``: ``devices`` devices, by default every device JAX has (one
    per core under the command line); None (unsharded) when that is one device."""
    n = len(jax.devices()) if devices is None else devices
    return None if n == 1 else shard.seed_mesh(n)


def run(args) -> int:
    path, cfg = resolve_config(args)
    out = check_out_dir(args.out if args.out else Path("runs") / path.stem)
    start, began = time.perf_counter(), time.time() - 1.0  # mtime granularity
    # Native MuJoCo's callback already steps all seeds on every core, from one device.
    mesh = run_mesh(1 if cfg.native and args.devices is None else args.devices)
    progress = Progress(cfg.task, enabled=not args.quiet)
    results = experiment.run_experiment(cfg, out, mesh=mesh, progress_fn=progress)
    for line in diverged_lines(results, cfg):
        err(line)
    name = tasks.display_name(cfg)
    curves.curves(
        out, cfg.methods, title=f"{name}: average cost, 95% bootstrap band over {cfg.seeds} seeds"
    )
    curves.trajectories(out, cfg.methods, units=tasks.position_units(cfg.task))
    tasks.figures(cfg, out)  # a task's own figures and summaries, from the saved results
    for line in summary_lines(results, cfg.methods, min(cfg.steps, experiment.eval_steps(cfg))):
        print(line)
    written = sorted(p.name for p in out.iterdir() if p.is_file() and p.stat().st_mtime >= began)
    print(f"wrote {out}/{', '.join(written)} in {time.perf_counter() - start:.1f} s")
    return 0
