"""Regenerate the paper's figures from one command (those whose tasks and methods exist here).

    python scripts/reproduce_paper.py                  # every paper sweep -> runs/paper
    python scripts/reproduce_paper.py --only arm --out DIR

For each task of PAPER whose sweep file exists and whose task is registered (envs.names()): run
its cells into OUT/<task> (a result store: rerunning skips finished cells, so an interrupted
reproduction resumes), print its summary table, then draw each [[figure]] of the sweep file into
OUT/figures/<name>.png. A figure whose methods are not all implemented yet is drawn with those
that are, and the missing ones are listed.

Expected run time on this machine (2 CPU cores, jax 0.10.2, seeds sharded over one host device
per core, empty compilation cache): see the closing note of the performance issue and the
README ("Sweeps"); it prints each task's wall time at the end.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from pgsd_jax import envs
from pgsd_jax.cli.sweep import Bar
from pgsd_jax.experiments import runtime
from pgsd_jax.experiments.config import repo_root
from pgsd_jax.experiments.sweeps import run as sweeps_run
from pgsd_jax.experiments.sweeps import spec, table

SWEEPS = repo_root() / "configs" / "sweeps"
PAPER = {
    "arm": SWEEPS / "paper_arm.toml",  # Sec. IV-A: Figs. 2-5
    "car": SWEEPS / "paper_car.toml",  # Sec. IV-B: Figs. 7-9 (the car branch)
    "quadruped": SWEEPS / "paper_quadruped.toml",  # Sec. IV-C (the quadruped branch)
}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="runs/paper", help="output directory")
    parser.add_argument("--only", help=f"comma-separated tasks of {sorted(PAPER)}")
    parser.add_argument("--quiet", action="store_true", help="no progress output")
    args = parser.parse_args()
    runtime.setup()  # as the pgsd command: one host device per core, the compilation cache
    chosen = args.only.split(",") if args.only else list(PAPER)
    out = Path(args.out)
    missing_any = False
    walls = {}
    for task in chosen:
        if task not in PAPER:
            sys.exit(f"reproduce_paper: unknown task {task!r}; expected some of {sorted(PAPER)}")
        path = PAPER[task]
        if task not in envs.names() or not path.exists():
            print(f"{task}: skipped (task or {path.name} not in this checkout yet)")
            missing_any = True
            continue
        start = time.perf_counter()
        sw = spec.load(path)
        mode = "off" if args.quiet else ("bar" if sys.stderr.isatty() else "lines")
        summary = sweeps_run.run_sweep(sw, out / task, progress=Bar(0, mode))
        print(f"{task}: {len(summary.ran)} cells run, {summary.skipped} already done")
        if summary.failed:
            print(f"{task}: failed cells {summary.failed}; see {out / task}/index.jsonl")
            return 1
        print(table.table(out / task))
        for figure_spec in sw.figures:
            figure, missing = table.figure(out / task, figure_spec, out / "figures")
            note = f" (without {', '.join(missing)}: not implemented yet)" if missing else ""
            print(f"{task}: {figure_spec['name']}: {figure or 'nothing to draw'}{note}")
            missing_any |= bool(missing)
        walls[task] = time.perf_counter() - start
    if missing_any:
        print("some figures are incomplete: see the notes above")
    for task, wall in walls.items():
        print(f"{task}: {wall:.0f} s wall")
    print(f"total: {sum(walls.values()):.0f} s wall")
    return 0


if __name__ == "__main__":
    sys.exit(main())
