"""The ``pgsd`` command.

    pgsd run [CONFIG] [--seeds N] [--steps T] [--methods pgsd,exact] [--out DIR] [--set K=V]
    pgsd sweep SWEEP.toml [--out DIR] ...; pgsd table DIR; pgsd plot DIR   (pgsd_jax.sweep_cli)

Bad input (an unknown task, method or key, a wrong shape of S, a non-positive step size) is
reported as ``pgsd: error: ...`` with exit status 2 before anything is compiled.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np


def _add_run(sub) -> None:
    p = sub.add_parser("run", help="learn with each method of a config; write results and plots")
    p.add_argument("config", nargs="?", help="experiment TOML (default: configs/arm.toml)")
    p.add_argument("--seeds", type=int, help="number of seeds (default: the config's)")
    p.add_argument("--steps", type=int, help="simulator steps per run (default: the config's)")
    p.add_argument("--methods", help="comma-separated estimators, e.g. pgsd,exact")
    p.add_argument("--out", help="output directory (default: runs/<config name>)")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override any config key, e.g. --set method.pgsd.alpha=3 (repeatable)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.add_argument(
        "--devices",
        type=int,
        help="shard the seeds over this many host devices (default: one per core, one when "
        "env.backend = native; 1: unsharded)",
    )
    p.set_defaults(handler=cmd_run)


def resolve_config(args):
    """Load args.config (or the default) with --set, --seeds, --steps, --methods applied."""
    from pgsd_jax import config

    path = Path(args.config) if args.config else config.default_config_path()
    raw = config.load_raw(path)
    for item in args.set:
        config.set_override(raw, item)
    if args.seeds is not None:
        raw["seeds"] = args.seeds
    if args.steps is not None:
        raw["steps"] = args.steps
    if args.methods is not None:
        raw["methods"] = [m.strip() for m in args.methods.split(",") if m.strip()]
    return path, config.from_dict(raw)


def summary_lines(results: dict, methods, last: int) -> list[str]:
    """One line per method: mean cost over the last ``last`` steps with its 95% CI."""
    from pgsd_jax import stats

    lines = []
    pd = results.get("pd_eval_cost")
    if pd is not None:
        lines.append(f"initial PD controller: mean one-step cost {np.mean(pd):.3e}")
    for name in methods:
        cost = np.array(results[f"{name}_cost"], np.float64)
        diverged = np.asarray(results[f"{name}_diverged"], bool)
        cost[diverged] = np.nan
        mean, lo, hi = stats.mean_ci(cost[:, -last:].mean(axis=1))
        lines.append(
            f"{name}: mean cost over the last {last} steps {mean:.3e} (95% CI {lo:.3e}..{hi:.3e}); "
            f"{int(diverged.sum())} of {len(diverged)} seeds diverged"
        )
    return lines


def run_mesh(devices: int | None):
    """The seed mesh of ``pgsd run``: ``devices`` devices, by default every device JAX has (one
    per core under the command line); None (unsharded) when that is one device."""
    import jax

    from pgsd_jax import shard

    n = len(jax.devices()) if devices is None else devices
    return None if n == 1 else shard.seed_mesh(n)


def cmd_run(args) -> int:
    import envs
    from pgsd_jax import experiment, plot

    path, cfg = resolve_config(args)
    out = Path(args.out) if args.out else Path("runs") / path.stem
    start = time.perf_counter()
    # Native MuJoCo's callback already steps all seeds on every core, from one device.
    mesh = run_mesh(1 if cfg.native and args.devices is None else args.devices)
    results = experiment.run_experiment(cfg, out, progress=not args.quiet, mesh=mesh)
    plot.curves(out, cfg.methods, title=f"{cfg.task}: average cost, 95% CI over {cfg.seeds} seeds")
    plot.trajectories(out, cfg.methods)
    task_figures = getattr(envs.load(cfg.task), "figures", None)
    if task_figures is not None:  # a task's own figures and summaries, from the saved results
        task_figures(out, cfg)
    for line in summary_lines(results, cfg.methods, min(cfg.steps, experiment.eval_steps(cfg))):
        print(line)
    print(
        f"wrote {out}/results.npz, meta.json, curves.png, trajectory.png "
        f"in {time.perf_counter() - start:.1f} s"
    )
    return 0


def _add_analysis(sub) -> None:
    from pgsd_jax.compare import _add_compare, _add_suggest_s

    _add_compare(sub)
    _add_suggest_s(sub)


def _add_tune(sub) -> None:
    from pgsd_jax.tune import _add_tune as add

    add(sub)


def _add_sweeps(sub) -> None:
    from pgsd_jax.sweep_cli import _add_plot, _add_sweep, _add_table

    for add in (_add_sweep, _add_table, _add_plot):
        add(sub)


COMMANDS = [_add_run, _add_tune, _add_analysis, _add_sweeps]


def main(argv=None, configure: bool = False) -> int:
    """Parse ``argv`` and run its command. ``configure`` (the console command) first sets the
    process-wide JAX settings of :mod:`pgsd_jax.runtime`: one host device per core (or
    ``--devices``) and the persistent compilation cache."""
    parser = argparse.ArgumentParser(
        prog="pgsd", description="Policy search via the signed derivative (Kolter & Ng, 2009)."
    )
    sub = parser.add_subparsers(dest="command", required=True)
    for add in COMMANDS:
        add(sub)
    args = parser.parse_args(argv)
    try:
        if configure:
            from pgsd_jax import runtime

            runtime.setup(getattr(args, "devices", None))
        return args.handler(args)
    except ValueError as err:
        print(f"pgsd: error: {err}", file=sys.stderr)
        return 2


def console() -> None:
    """The ``pgsd`` console command (and ``python -m pgsd_jax.cli``)."""
    sys.exit(main(configure=True))


if __name__ == "__main__":
    console()
