"""``pgsd sweep``: run a sweep's cells into a resumable result store.

    pgsd sweep SWEEP.toml [--out DIR] [--set K=V] [--devices N] [--split seeds|cells] [--quiet]
               [--progress] [--coordinator HOST:PORT --num-processes P --process-id I |
               --distributed]

Runs the cells of a sweep file into a store (:mod:`pgsd_jax.experiments.sweeps.store`) and skips the
cells already there; rerunning the same command after an interrupt resumes it. SIGTERM (what
Slurm sends at the time limit) is handled like Ctrl-C: the cell in flight is logged as
interrupted.
"""

from __future__ import annotations

import signal
import sys
import time
from pathlib import Path

import jax

from pgsd_jax.cli.common import check_out_dir
from pgsd_jax.experiments.sweeps import spec
from pgsd_jax.experiments.sweeps.run import Interrupted, run_sweep
from pgsd_jax.learning import shard


def add_parser(sub) -> None:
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
    p.set_defaults(handler=run)


class Bar:
    """Progress over cells and, inside a cell, over chunks of steps.

    mode 'bar': one line rewritten in place (a terminal); 'lines': one line per finished cell;
    'off': nothing. Called on the host between jitted chunks, never inside them."""

    def __init__(self, total: int, mode: str = "off", stream=None):
        self.total, self.mode = total, mode
        self.stream = stream or sys.stderr
        self.start = time.perf_counter()
        self.index, self.cell = 0, None

    def begin(self, index: int, total: int, cell):
        """Start cell ``index`` (0-based); returns the per-chunk callback for learn()."""
        self.index, self.total, self.cell = index, total, cell
        self.cell_start = time.perf_counter()
        self(0)
        return self if self.mode == "bar" else None

    def __call__(self, done: int) -> None:
        if self.mode != "bar":
            return
        steps = self.cell.config.steps
        k = int(20 * self.index / max(self.total, 1))
        line = (
            f"[{'#' * k}{'.' * (20 - k)}] cell {self.index + 1}/{self.total} "
            f"{self.cell.name}: {done}/{steps} steps "
            f"{time.perf_counter() - self.cell_start:5.1f} s (sweep {self.elapsed():6.1f} s)"
        )
        print(f"\r{line[:150]:<150}", end="", file=self.stream, flush=True)

    def end(self, status: str, wall: float, diverged: int = 0) -> None:
        if self.mode == "off":
            return
        tail = f", {diverged} seeds diverged" if diverged else ""
        line = (
            f"cell {self.index + 1}/{self.total} {self.cell.name} [{self.cell.hash}]: "
            f"{status} in {wall:.1f} s{tail}"
        )
        lead = "\r" if self.mode == "bar" else ""
        print(f"{lead}{line:<150}"[: len(lead) + 150].rstrip(), file=self.stream, flush=True)

    def elapsed(self) -> float:
        return time.perf_counter() - self.start


def _interrupt(signum, frame):
    raise Interrupted(f"signal {signum}")


def run(args) -> int:
    explicit = (args.coordinator, args.num_processes, args.process_id)
    if args.distributed or any(v is not None for v in explicit):
        shard.initialize(*explicit)  # before anything touches a device
    path = Path(args.sweep)
    sw = spec.load(path, tuple(args.set))
    out = check_out_dir(args.out if args.out else Path("runs") / "sweeps" / path.stem)
    mesh = None if args.devices is None else shard.seed_mesh(args.devices)
    if args.quiet:
        mode = "off"
    else:
        mode = "bar" if args.progress or sys.stderr.isatty() else "lines"
    previous = signal.signal(signal.SIGTERM, _interrupt)
    try:
        summary = run_sweep(sw, out, mesh=mesh, split=args.split, progress=Bar(0, mode))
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
