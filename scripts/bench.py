"""Benchmarks: throughput ratios measured side by side in one run (never asserted in tests).

    python scripts/bench.py                 # every section
    python scripts/bench.py --only arm      # one section (comma-separated list)

Each section prints its measurements and the ratios its issue targets. Sections:
    arm   learner env-steps/s (PGSD, exact) at 20 and 1000 seeds against native MuJoCo C
          forward-only throughput on the same MJCF; wall time of the default `pgsd run`.
    sweep the arm's PGSD learner at 1000 seeds sharded over 2 forced host devices against 1
          (a subprocess, since XLA flags precede jax's import); the result store's and the
          progress bar's overhead per cell as a percentage of the cell's compute.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time

from pgsd_jax import benchmark, config, experiment


def section_arm(args) -> None:
    import envs.arm as arm

    cfg = config.load(config.default_config_path())
    problem = experiment.build_problem(cfg)
    mj_model = arm.load_native()
    print("== arm (MJX, two-link; native = mujoco.rollout, 2 threads, open loop) ==")
    rows = {}
    for seeds, steps in ((20, 2000), (1000, 500)):
        native = benchmark.native_rate(mj_model, seeds, steps)
        for name in ("pgsd", "exact"):
            r = benchmark.learner_rate(problem, cfg.method[name], seeds, steps)
            rows[name, seeds] = r
            print(
                f"{name:>6} learner  seeds={seeds:5d}  {r.steps_per_s:12,.0f} env-steps/s  "
                f"(compile {r.compile_s:5.1f} s)  = {r.steps_per_s / native:5.2f}x native"
            )
        print(f"{'native':>6} forward  seeds={seeds:5d}  {native:12,.0f} steps/s")
        rows["native", seeds] = native
    pg = rows["pgsd", 1000].steps_per_s
    print(
        f"ratio PGSD learner / native forward at 1000 seeds: {pg / rows['native', 1000]:.2f} "
        "(target >= 0.5)"
    )
    for seeds in (20, 1000):
        ratio = rows["pgsd", seeds].steps_per_s / rows["exact", seeds].steps_per_s
        print(f"ratio exact / PGSD time per step at {seeds} seeds: {ratio:.2f} (target <= 8)")
    with tempfile.TemporaryDirectory() as out:
        start = time.perf_counter()
        subprocess.run(
            [sys.executable, "-m", "pgsd_jax.cli", "run", "--out", out, "--quiet"],
            check=True,
            stdout=subprocess.DEVNULL,
        )
        wall = time.perf_counter() - start
    print(
        f"default `pgsd run` (20 seeds x 2000 steps x 2 methods, compile included): {wall:.1f} s "
        "(target < 90 s)"
    )
    print(f"peak resident memory (this process or the run): {benchmark.peak_rss_gib():.2f} GiB")


SHARDED = """
import json, sys
from pgsd_jax import benchmark, config, experiment, shard
cfg = config.load(config.default_config_path())
problem = experiment.build_problem(cfg)
seeds, steps = int(sys.argv[1]), int(sys.argv[2])
rates = {str(d): benchmark.sharded_rate(problem, cfg.method["pgsd"], seeds, steps,
                                        shard.seed_mesh(d)) for d in (1, 2)}
rates["none"] = benchmark.sharded_rate(problem, cfg.method["pgsd"], seeds, steps, None)
print(json.dumps(rates))
"""


def section_sweep(args) -> None:
    import json
    import os

    from pgsd_jax import sweep

    print("== sweep (arm, PGSD learner through experiment.learn: chunks, seeds sharded) ==")
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=2"}
    for seeds, steps in ((1000, 500), (20, 2000)):
        proc = subprocess.run(
            [sys.executable, "-c", SHARDED, str(seeds), str(steps)],
            env=env,
            capture_output=True,
            text=True,
            check=True,
        )
        rates = json.loads(proc.stdout.strip().splitlines()[-1])
        print(
            f"seeds={seeds:5d} steps={steps}: 1 device {rates['1']:12,.0f} env-steps/s, "
            f"2 devices {rates['2']:12,.0f}, unsharded {rates['none']:12,.0f}; "
            f"ratio 2/1 devices {rates['2'] / rates['1']:.2f}"
            + (" (target >= 1.5)" if seeds == 1000 else "")
        )
    base = config.default_config_path()
    for seeds in (20, 1000):
        raw = {"base": str(base), "axes": {"method": ["pgsd"], "seeds": [seeds]}}
        cell = sweep.from_dict(raw).cells[0]
        problem = experiment.build_problem(cell.config)
        with tempfile.TemporaryDirectory() as out:
            o = benchmark.cell_overhead(cell, problem, out)
        print(
            f"cell seeds={seeds:5d} steps={cell.config.steps}: compute {o.compute:6.2f} s "
            f"(one jitted call), chunked + progress {o.chunked:6.2f} s, store {o.store:5.3f} s; "
            f"overhead {o.percent:5.1f}% of compute (target < 2%); in CPU time: compute "
            f"{o.compute_cpu:6.2f} s, chunked {o.chunked_cpu:6.2f} s, overhead "
            f"{o.percent_cpu:5.1f}%"
        )


SECTIONS = {"arm": section_arm, "sweep": section_sweep}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", help=f"comma-separated sections of {sorted(SECTIONS)}")
    args = parser.parse_args()
    chosen = args.only.split(",") if args.only else list(SECTIONS)
    for name in chosen:
        if name not in SECTIONS:
            sys.exit(f"bench: unknown section {name!r}; expected some of {sorted(SECTIONS)}")
        SECTIONS[name](args)


if __name__ == "__main__":
    main()
