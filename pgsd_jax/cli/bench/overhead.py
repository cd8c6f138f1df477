"""Where the time goes: seed sharding and the sweep store's overhead per cell, and a per-stage
profile of each learner (the simulator step, the closed loop, the executed windows, the learner).
"""

from __future__ import annotations

import dataclasses
import io
import json
import tempfile

import jax
import jax.numpy as jnp

import pgsd_jax.envs.arm as arm
from pgsd_jax.cli.bench import common
from pgsd_jax.cli.sweep import Bar
from pgsd_jax.core.rollout import rollout
from pgsd_jax.experiments import bench, config, experiment
from pgsd_jax.experiments.sweeps import spec
from pgsd_jax.interop import native
from pgsd_jax.learning import shard
from pgsd_jax.learning.learn import window_keys

TWO_DEVICES = "--xla_force_host_platform_device_count=2"


def section_sweep_rates(args) -> None:
    """The PGSD learner's env-steps/s at ``--size SEEDS,STEPS`` on 1 and 2 devices and
    unsharded, as one JSON line: run by section_sweep in a process with 2 forced host devices."""
    seeds, steps = (int(x) for x in args.size.split(","))
    cfg = config.load(config.default_config_path())
    problem, method = experiment.build_problem(cfg), cfg.method["pgsd"]
    rates = {str(d): bench.sharded_rate(problem, method, seeds, steps, shard.seed_mesh(d))
             for d in (1, 2)}  # fmt: skip
    rates["none"] = bench.sharded_rate(problem, method, seeds, steps, None)
    print(json.dumps(rates))


def section_sweep(args) -> None:
    """The arm's PGSD learner sharded over 2 forced host devices against 1; the result store's and
    the progress bar's overhead per cell."""
    print("== sweep (arm, PGSD learner through experiment.learn: chunks, seeds sharded) ==")
    for seeds, steps in ((1000, 500), (20, 2000)):
        # a fresh process: the forced device count is an XLA flag, read when JAX starts
        out = common.child(["--only", "sweep_rates", "--size", f"{seeds},{steps}"], (TWO_DEVICES,))
        rates = json.loads(out.strip().splitlines()[-1])
        print(
            f"seeds={seeds:5d} steps={steps}: 1 device {rates['1']:12,.0f} env-steps/s, "
            f"2 devices {rates['2']:12,.0f}, unsharded {rates['none']:12,.0f}; "
            f"ratio 2/1 devices {rates['2'] / rates['1']:.2f}"
            + (" (target >= 1.5)" if seeds == 1000 else "")
        )
    base = config.default_config_path()
    for seeds in (20, 1000):
        raw = {"base": str(base), "axes": {"method": ["pgsd"], "seeds": [seeds]}}
        cell = spec.from_dict(raw).cells[0]
        problem = experiment.build_problem(cell.config)
        with tempfile.TemporaryDirectory() as out:
            o = bench.cell_overhead(cell, problem, out, Bar(0, "bar", io.StringIO()))
        print(
            f"cell seeds={seeds:5d} steps={cell.config.steps}: compute {o.compute:6.2f} s "
            f"(one jitted call), chunked + progress {o.chunked:6.2f} s, store {o.store:5.3f} s; "
            f"overhead {o.percent:5.1f}% of compute (target < 2%); in CPU time: compute "
            f"{o.compute_cpu:6.2f} s, chunked {o.chunked_cpu:6.2f} s, overhead "
            f"{o.percent_cpu:5.1f}%"
        )


PROFILE_RUNS = {  # task: (config, seeds, steps, methods)
    "arm": ("arm.toml", 1000, 500, ("pgsd", "exact")),
    "arm_jax": ("arm.toml", 1000, 500, ("pgsd", "exact")),
    "car": ("car.toml", 10, 250, ("pgsd", "exact")),
    "car_native": ("car.toml", 10, 250, ("pgsd",)),  # env.backend = "native"
    "quadruped": ("quadruped.toml", 20, 10, ("pgsd", "exact", "finite_diff")),
}


def _profile_task(name: str) -> str:
    """One line of the profile section for PROFILE_RUNS[name]."""
    path, seeds, steps, methods = PROFILE_RUNS[name]
    cfg = config.load(config.repo_root() / "configs" / path)
    if name == "arm_jax":
        cfg = dataclasses.replace(cfg, env=arm.Config(backend="jax"))
    if name.endswith("_native"):
        cfg = dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, backend="native"))
    problem = experiment.build_problem(cfg)
    task, params, H = problem.task, problem.params, problem.H
    keys = jax.random.split(jax.random.PRNGKey(0), seeds)
    x0 = jax.vmap(lambda k: task.init(params, k))(keys)
    u0 = jnp.zeros(task.m)

    def sim(x, k):
        step = lambda x, _: (task.step(params, x, u0), None)  # noqa: E731
        return jax.lax.scan(step, x, None, length=steps)[0]

    def closed(x, k):
        def body(x, t):
            phi = task.features(params, task.observe(params, x, t), t)
            return task.step(params, x, phi @ problem.theta0), None

        return jax.lax.scan(body, x, jnp.arange(steps))[0]

    def windows(x, k):
        def body(carry, _):
            x, t, key = carry
            key, k_roll, _ = window_keys(key)
            trace, x = rollout(problem, problem.theta0, x, t, u0, k_roll, H)
            return (x, t + H, key), trace.s[-1]

        return jax.lax.scan(body, (x, jnp.int32(0), k), None, length=steps // H)[1]

    rows = []
    for label, fn in (("step", sim), ("closed loop", closed), ("rollout", windows)):
        run = jax.jit(jax.vmap(fn))
        jax.block_until_ready(run(x0, keys))
        rows.append((label, bench.best_of(lambda run=run: run(x0, keys), 2)))
    for method in methods:
        r = bench.learner_rate(problem, cfg.method[method], seeds, steps, repeats=2)
        rows.append((f"{method} learner", r.seconds))
    if name.endswith("_native"):
        # The native learner's time apart: the same learner with the physics callback replaced
        # by one that returns its input (the callback's own cost), then by a JAX no-op (the
        # learner's JAX work alone); the physics is the rest.
        def echo(p, x, u):  # the native step's own callback (host_call), returning x
            flat = jnp.concatenate([x[0], x[1], 0 * u])
            n = x[0].shape[-1] + x[1].shape[-1]
            out = native.host_call(
                lambda a: a[..., :n], jax.ShapeDtypeStruct((n,), flat.dtype), flat
            )
            return out[..., : x[0].shape[-1]], out[..., x[0].shape[-1] :]

        def still(p, x, u):
            return jax.tree.map(lambda a: a + 0 * jnp.sum(u), x)

        for label, step in (("an identity callback", echo), ("a JAX no-op", still)):
            other = problem.replace(task=task._replace(step=step))
            r = bench.learner_rate(other, cfg.method[methods[0]], seeds, steps, repeats=2)
            rows.append((f"{methods[0]} learner with {label} step", r.seconds))
    base = rows[0][1]
    line = ", ".join(f"{lab} {1e9 * t / (seeds * steps):,.0f}" for lab, t in rows)
    ratio = ", ".join(f"{lab} {t / base:.2f}x" for lab, t in rows[1:])
    return f"{name} ({seeds} seeds x {steps} steps): {line} ns/step; vs step: {ratio}"


def section_profile(args) -> None:
    """Where a learner's time goes, by stages measured alone on one device: the simulator step
    (fixed control), the closed loop (observe, features, policy), the executed windows with
    their noise and trace (rollout), and each full learner."""
    print("== profile (one device; ns per env step, all seeds at once) ==")
    for name in args.profile.split(","):
        if name not in PROFILE_RUNS:
            raise ValueError(
                f"--profile: unknown task {name!r}; expected some of {sorted(PROFILE_RUNS)}"
            )
        print(_profile_task(name), flush=True)
