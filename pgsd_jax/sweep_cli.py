"""The ``pgsd sweep``, ``pgsd table`` and ``pgsd plot`` commands.

    pgsd sweep SWEEP.toml [--out DIR] [--set K=V] [--devices N] [--split seeds|cells] [--quiet]
               [--coordinator HOST:PORT --num-processes P --process-id I | --distributed]
    pgsd table DIR [--where K=V]
    pgsd plot DIR [--by KEY,...] [--where K=V] [--out FILE]

``pgsd sweep`` runs the cells of a sweep file into a store (pgsd_jax.store) and skips the cells
already there; rerunning the same command after an interrupt resumes it. SIGTERM (what Slurm
sends at the time limit) is handled like Ctrl-C: the cell in flight is logged as interrupted.
"""

from __future__ import annotations

import signal
import sys
from pathlib import Path


def _add_sweep(sub) -> None:
    p = sub.add_parser("sweep", help="run a sweep's cells into a resumable result store")
    p.add_argument("sweep", help="sweep TOML (see configs/sweeps/)")
    p.add_argument("--out", help="store directory (default: runs/sweeps/<sweep name>)")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a key of the base config for every cell (repeatable)",
    )
    p.add_argument(
        "--devices", type=int, help="devices for a cell's seeds (default: all JAX devices)"
    )
    p.add_argument(
        "--split",
        choices=("seeds", "cells"),
        default="seeds",
        help="multi-process: 'seeds' runs each cell over all processes' devices; 'cells' "
        "gives each process its own cells on its own devices",
    )
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.add_argument(
        "--progress",
        action="store_true",
        help="draw the progress bar even when stderr is not a terminal",
    )
    p.add_argument("--coordinator", help="jax.distributed coordinator HOST:PORT (process 0)")
    p.add_argument("--num-processes", type=int, help="jax.distributed process count")
    p.add_argument("--process-id", type=int, help="jax.distributed index of this process")
    p.add_argument(
        "--distributed",
        action="store_true",
        help="join a multi-process run detected from the environment (Slurm, Open MPI, ...)",
    )
    p.set_defaults(handler=cmd_sweep)


def _interrupt(signum, frame):
    from pgsd_jax.sweep import Interrupted

    raise Interrupted(f"signal {signum}")


def cmd_sweep(args) -> int:
    from pgsd_jax import shard

    explicit = (args.coordinator, args.num_processes, args.process_id)
    if args.distributed or any(v is not None for v in explicit):
        shard.initialize(*explicit)  # before anything touches a device
    import jax

    from pgsd_jax import sweep

    path = Path(args.sweep)
    sw = sweep.load(path, tuple(args.set))
    out = Path(args.out) if args.out else Path("runs") / "sweeps" / path.stem
    mesh = None if args.devices is None else shard.seed_mesh(args.devices)
    if args.quiet:
        mode = "off"
    else:
        mode = "bar" if args.progress or sys.stderr.isatty() else "lines"
    previous = signal.signal(signal.SIGTERM, _interrupt)
    try:
        summary = sweep.run(sw, out, mesh=mesh, split=args.split, progress=mode)
    except KeyboardInterrupt:
        print(f"pgsd: interrupted; rerun the same command to resume ({out})", file=sys.stderr)
        return 130
    finally:
        signal.signal(signal.SIGTERM, previous)
    if jax.process_index() == 0:
        mine = f" ({len(summary.ran)} by this process)" if jax.process_count() > 1 else ""
        print(
            f"sweep {path.stem}: {summary.total} cells: {summary.skipped} already done, "
            f"{summary.finished - summary.skipped} run now{mine}, {len(summary.failed)} failed, "
            f"{summary.wall_s:.1f} s; store {out}"
        )
        for name in summary.failed:
            print(f"  failed: {name} (see {out}/index.jsonl)", file=sys.stderr)
    return 1 if summary.failed else 0


def _add_table(sub) -> None:
    p = sub.add_parser("table", help="summary table of a sweep's store")
    p.add_argument("store", help="store directory of `pgsd sweep`")
    p.add_argument("--where", action="append", default=[], metavar="KEY=VALUE")
    p.set_defaults(handler=cmd_table)


def cmd_table(args) -> int:
    from pgsd_jax import sweep_report as report

    print(report.table(args.store, report.parse_where(args.where)))
    return 0


def _add_plot(sub) -> None:
    p = sub.add_parser("plot", help="learning curves (95%% CI) from a sweep's store")
    p.add_argument("store", help="store directory of `pgsd sweep`")
    p.add_argument("--by", help="comma-separated keys: one line per value, seeds pooled")
    p.add_argument("--where", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--out", help="figure file (default: STORE/curves.png)")
    p.add_argument("--bin", type=int, default=20, help="steps per bin of the curves")
    p.set_defaults(handler=cmd_plot)


def cmd_plot(args) -> int:
    from pgsd_jax import sweep_report as report

    by = [k.strip() for k in args.by.split(",") if k.strip()] if args.by else None
    out = Path(args.out) if args.out else Path(args.store) / "curves.png"
    path = report.curves(args.store, out, by, report.parse_where(args.where), args.bin)
    print(f"wrote {path}")
    return 0
