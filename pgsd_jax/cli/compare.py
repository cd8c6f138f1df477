"""``pgsd compare``: exact vs signed (and every other) gradient on the same windows of a run.

    pgsd compare [CONFIG] [--seeds N] [--steps T] [--every K] [--estimators a,b] [--learner M]
                 [--out DIR] [--set K=V] [--quiet]

Writes compare.npz, compare.md and figures under DIR (default runs/<config name>_compare);
prints compare.md.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from pgsd_jax.cli.common import add_config_arguments, check_out_dir, err, resolve_config
from pgsd_jax.experiments.procedures.compare import run_compare, write_report
from pgsd_jax.plotting import compare as compare_plot


def add_parser(sub) -> None:
    p = sub.add_parser(
        "compare",
        help="exact vs signed (and other) gradients on the same "
        "windows of a learning run; Theorem 1's epsilon and kappa(D)",
    )
    add_config_arguments(
        p,
        steps_help="simulator steps of the run (default: the config's)",
        set_help="override any config key (repeatable)",
    )
    p.add_argument(
        "--every",
        type=int,
        help="analyse a window every N updates (default: about 100 windows per seed)",
    )
    p.add_argument(
        "--estimators", help="comma-separated estimators to compare (default: all registered)"
    )
    p.add_argument(
        "--learner", help="the method whose run gives the windows (default: the config's first)"
    )
    p.add_argument("--out", help="output directory (default: runs/<config name>_compare)")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.set_defaults(handler=run, methods=None)


def run(args) -> int:
    path, cfg = resolve_config(args)
    out = check_out_dir(args.out if args.out else Path("runs") / f"{path.stem}_compare")
    names = [x.strip() for x in args.estimators.split(",")] if args.estimators else None
    learner = args.learner or cfg.methods[0]
    start = time.perf_counter()

    def progress(stage: str, seconds: float) -> None:
        if args.quiet:
            return
        what = {
            "learned": f"learned with {learner} ({cfg.seeds} seeds, {cfg.steps} steps)",
            "measured": f"measured the estimators on {cfg.seeds} seeds' windows",
        }[stage]
        err(f"[{cfg.task}] compare: {what} in {seconds:.1f} s")

    arrays = run_compare(cfg, learner, names, args.every, out, progress)
    text = write_report(arrays, out, f"Config `{path}`; `pgsd compare {' '.join(sys.argv[2:])}`.")
    figs = compare_plot.all_figures(out)
    print(text)
    print(
        f"wrote {out}/compare.npz, compare.md, {', '.join(p.name for p in figs)} in "
        f"{time.perf_counter() - start:.1f} s"
    )
    return 0
