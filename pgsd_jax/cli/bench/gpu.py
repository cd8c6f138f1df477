"""The PGSD learner on a lent accelerator at large seed counts (named only)."""

from __future__ import annotations

import os

import jax

from pgsd_jax.experiments import bench, config, experiment, tasks


def _if_fits(fn, *args):
    """fn(*args), or None if the device ran out of memory (anything else is raised)."""
    try:
        return fn(*args)
    except Exception as err:  # XlaRuntimeError: RESOURCE_EXHAUSTED / out of memory
        text = str(err).lower()
        if "resource_exhausted" in text or "out of memory" in text:
            return None
        raise


def section_gpu(args) -> None:
    """The PGSD learner on JAX's default device (a GPU where there is one) at large seed counts
    against native MuJoCo C on every core; prepared as one short script for a lent device."""
    device = jax.devices()[0]
    threads = os.cpu_count() or 1
    counts = [int(c) for c in args.gpu_seeds.split(",")]
    print(
        f"== gpu (learners on {device.platform}: {device.device_kind}; native C: {threads} "
        "threads, open loop) =="
    )
    if device.platform == "cpu":
        print("   no accelerator here: JAX's default device is the CPU (numbers are a dry run)")
    runs = (  # name, config, control steps per seed
        ("arm", config.default_config_path(), 100),
        ("car", config.repo_root() / "configs" / "car.toml", 50),
    )
    for name, path, steps in runs:
        cfg = config.load(path, ('methods=["pgsd"]',))
        problem, method = experiment.build_problem(cfg), cfg.method["pgsd"]
        mj_model, bridge = tasks.native_model(cfg.task, cfg.env)
        sub = bridge.substeps  # physics steps per control step
        for seeds in counts:
            r = _if_fits(bench.learner_rate, problem, method, seeds, steps, 2)
            if r is None:
                print(f"{name:>4} pgsd learner seeds={seeds:8d}  out of device memory")
                break
            native = bench.native_rate(mj_model, seeds, steps * sub, threads, 1) / sub
            print(
                f"{name:>4} pgsd learner seeds={seeds:8d}  {r.steps_per_s:14,.0f} env-steps/s "
                f"(compile {r.compile_s:5.1f} s) = {r.steps_per_s / native:7.2f}x native C "
                f"({native:,.0f} on {threads} threads)"
            )
        seeds, largest = counts[-1], None
        while seeds <= args.gpu_max_seeds:  # double until one update no longer fits
            if _if_fits(bench.learner_rate, problem, method, seeds, problem.H, 1) is None:
                break
            largest, seeds = seeds, 2 * seeds
        print(
            f"{name:>4} largest seed count whose update fits (doubling from {counts[-1]} up to "
            f"{args.gpu_max_seeds}): {largest}"
        )
