"""Benchmarks: throughput ratios measured side by side in one run (never asserted in tests).

    python scripts/bench.py                 # every section
    python scripts/bench.py --only arm      # one section (comma-separated list)

Each section prints its measurements and the ratios its issue targets. Sections:
    arm   learner env-steps/s (PGSD, exact on MJX; PGSD on the hand-written JAX arm), seeds
          sharded over one host device per core, at 20 and 1000 seeds, against native MuJoCo C
          forward-only throughput on the same MJCF; wall time and peak memory of the default
          `pgsd run`, with an empty compilation cache and again with the cache it filled.
    car   car learner control-steps/s at 10 seeds (PGSD, exact; the exact learner on native
          MuJoCo C with finite-difference Jacobians as a ratio to MJX's; PGSD with its step on
          native MuJoCo C, env.backend = "native", at 10 and 100 seeds) against native MuJoCo C
          stepping car.xml forward (control steps = substeps physics steps); wall time of
          `pgsd run configs/car.toml`.
    quadruped  simulated jumps (trials) per second at 20 seeds: MJX (vmapped), the PGSD,
          exact and finite-difference learners (and PGSD on native MuJoCo C), against native
          MuJoCo C (mujoco.rollout) on the same MJCF and targets; wall time of
          `pgsd run configs/quadruped.toml`.
    baselines  per method of Fig. 4/5 on the arm at 20 seeds: simulator steps and wall time per
          update (after compiling), as ratios to PGSD, measured in one run; LQR's planning time.
    profile  per task, ns per env step of the simulator step alone, the closed loop, the
          executed windows (rollout with noise and trace) and each full learner, one device
          (`--profile arm,car` to choose tasks): where the learners' time goes. car_native
          (the car on native MuJoCo C) adds its PGSD learner with the physics callback replaced
          by one returning its input, then by a JAX no-op: the callback's cost and the JAX
          work, the physics being the rest.
    policy  the arm's PGSD learner at 1000 seeds with the residual MLP policy (hidden 32x32,
          [policy] kind = "residual_mlp") against the linear policy: time per update and
          env-steps/s, and their ratio (seeds sharded over one host device per core).
    mjcf  per shipped MJCF config (configs/mjcf_*.toml), each in its own process with the XLA
          flags its task asks for: compile time, PGSD learner env-steps/s at 20 and 1000
          seeds against native MuJoCo C forward-only on the same MJCF (2 threads), the exact
          learner's time per step as a ratio to PGSD's (at 20 seeds, on native C with its
          finite-difference Jacobians, then on MJX); then a hinge chain's
          vmapped MJX step at depths 2-10 with and without --xla_cpu_use_fusion_emitters=false
          (pgsd_jax.envs._mjx: why deep trees get that flag).
    emitters  per paper task (arm, car, quadruped), each learner of its config at the bench
          sizes, in fresh processes with and without --xla_cpu_use_fusion_emitters=false
          (XLA CPU's older emitters), alternated (default, flag, then flag, default; --rounds):
          compile s and env-steps/s of each, and the ratios flag/default. Which tasks gain.
    models  time per update of PGSD, exact and the approximate-model gradient (scaled masses
          at the trace and along a model replay; the linearised arm) on the arm (20 seeds) and
          the car (10 seeds), as ratios to PGSD.
    gpu   (for a lent device; not part of the default run) the arm's and the car's PGSD learner
          env-steps/s on JAX's default device at 1e3, 1e4, 1e5 seeds (--gpu-seeds) against native
          C on every core, and the largest seed count whose update fits in device memory
          (doubling up to --gpu-max-seeds). One short script: `python scripts/bench.py --only gpu`.
    peers (named only: it needs brax) env-steps/s of brax's ARS, PPO (linear) and PPO (default
          MLP) trainers on the arm and the car beside the PGSD learner's, one seed each, in one
          run: brax's own ``training/sps`` of the last epoch for the trainers, a steady jitted
          call for PGSD (docs/peers.md has the same rates from the full comparison).
    sweep the arm's PGSD learner at 1000 seeds sharded over 2 forced host devices against 1
          (a subprocess, since XLA flags precede jax's import); the result store's and the
          progress bar's overhead per cell as a percentage of the cell's compute.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import io
import subprocess
import sys
import tempfile
import time

from pgsd_jax.cli.sweep import Bar
from pgsd_jax.experiments import bench, config, experiment, runtime

_NATIVE = ("env.backend=native", 'methods=["pgsd"]')  # the PGSD learner on native MuJoCo C


def _mesh():
    """The seeds sharded over every host device (one per core, see main), None on one."""
    import jax

    from pgsd_jax.learning import shard

    return shard.seed_mesh() if len(jax.devices()) > 1 else None


def _timed_run(argv: list[str], cache: str | None = None) -> tuple[float, float]:
    """(wall s, peak GiB) of ``pgsd run ARGV --quiet`` in a subprocess; ``cache``: its
    compilation cache directory (None: off)."""
    import os

    env = {**os.environ, "PGSD_CACHE_DIR": cache or "off"}
    return bench.run_command([sys.executable, "-m", "pgsd_jax.cli", "run", *argv, "--quiet"], env)


def section_arm(args) -> None:
    import dataclasses

    import jax

    import pgsd_jax.envs.arm as arm

    cfg = config.load(config.default_config_path())
    problem = experiment.build_problem(cfg)
    fast = experiment.build_problem(dataclasses.replace(cfg, env=arm.Config(backend="jax")))
    mesh = _mesh()
    mj_model = arm.load_native()
    devices = len(jax.devices())
    print(
        f"== arm (MJX two-link; learners on {devices} host devices, seeds sharded; native = "
        "mujoco.rollout, 2 threads, open loop) =="
    )
    rows = {}
    for seeds, steps in ((20, 2000), (1000, 500)):
        native = bench.native_rate(mj_model, seeds, steps)
        runs = [("pgsd", problem, mesh), ("exact", problem, mesh), ("pgsd", fast, mesh)]
        if mesh is not None:
            runs.append(("pgsd", problem, None))
        for name, prob, m in runs:
            label = name + (" (JAX arm)" if prob is fast else "") + (" 1 dev" if m is None else "")
            r = bench.learner_rate(prob, cfg.method[name], seeds, steps, mesh=m)
            rows[label, seeds] = r.steps_per_s
            print(
                f"{label:>16} learner  seeds={seeds:5d}  {r.steps_per_s:12,.0f} env-steps/s  "
                f"(compile {r.compile_s:5.1f} s)  = {r.steps_per_s / native:6.2f}x native"
            )
        print(f"{'native':>16} forward  seeds={seeds:5d}  {native:12,.0f} steps/s")
        rows["native", seeds] = native
    native = rows["native", 1000]
    print(
        f"ratio PGSD learner / native forward at 1000 seeds: {rows['pgsd', 1000] / native:.2f} "
        "(target >= 1.5)"
    )
    if mesh is not None:
        print(
            f"ratio PGSD learner sharded / one device at 1000 seeds: "
            f"{rows['pgsd', 1000] / rows['pgsd 1 dev', 1000]:.2f}"
        )
    for seeds in (20, 1000):
        ratio = rows["pgsd", seeds] / rows["exact", seeds]
        print(f"ratio exact / PGSD time per step at {seeds} seeds: {ratio:.2f} (target <= 3)")
    print(
        f"ratio PGSD learner on the JAX arm / native forward at 1000 seeds: "
        f"{rows['pgsd (JAX arm)', 1000] / native:.2f} (target >= 20)"
    )
    with tempfile.TemporaryDirectory() as out, tempfile.TemporaryDirectory() as cache:
        cold, cold_mem = _timed_run(["--out", out], cache)
        warm, warm_mem = _timed_run(["--out", out], cache)
    print(
        f"default `pgsd run` (20 seeds x 2000 steps x 2 methods, compile included): first run "
        f"{cold:.1f} s (empty compilation cache), second run {warm:.1f} s (target < 30 s); "
        f"peak resident memory {max(cold_mem, warm_mem):.2f} GiB (target < 4 GiB)"
    )


def section_car(args) -> None:
    import os

    import pgsd_jax.envs.car as car

    path = config.repo_root() / "configs" / "car.toml"
    cfg = config.load(path)
    problem = experiment.build_problem(cfg)
    sub = cfg.env.substeps
    seeds, steps = cfg.seeds, 500
    print(
        f"== car (MJX, 4 sphere wheels on a plane, {sub} substeps per control step; native = "
        "mujoco.rollout, 2 threads, open loop) =="
    )
    native = bench.native_rate(car.native_model(cfg.env), seeds, steps * sub) / sub
    print(f"{'native':>6} forward  seeds={seeds:3d}  {native:10,.0f} control-steps/s")
    for name in ("pgsd", "exact"):
        r = bench.learner_rate(problem, cfg.method[name], seeds, steps, repeats=2)
        print(
            f"{name:>6} learner  seeds={seeds:3d}  {r.steps_per_s:10,.0f} control-steps/s  "
            f"(compile {r.compile_s:5.1f} s)  = {r.steps_per_s / native:6.3f}x native"
        )
    exact_mjx = r.steps_per_s
    exact_native = config.load(path, ("env.backend=native", 'methods=["exact"]',
                                      f"method.exact.seed_batch={seeds}"))  # fmt: skip
    r = bench.learner_rate(
        experiment.build_problem(exact_native), exact_native.method["exact"], seeds, steps, 2
    )
    print(
        f" exact learner on native C, Jacobians by finite differences (env.backend = 'native') "
        f"seeds={seeds:3d}  {r.steps_per_s:10,.0f} control-steps/s  (compile {r.compile_s:5.1f} "
        f"s) = {r.steps_per_s / exact_mjx:5.1f}x the MJX exact learner (target >= 3)"
    )
    on_native = experiment.build_problem(config.load(path, _NATIVE))
    for n in (seeds, 10 * seeds):
        forward = native if n == seeds else bench.native_rate(
            car.native_model(cfg.env), n, steps * sub) / sub  # fmt: skip
        r = bench.learner_rate(on_native, cfg.method["pgsd"], n, steps, repeats=2)
        print(
            f"  pgsd learner on native C (env.backend = 'native') seeds={n:3d}  "
            f"{r.steps_per_s:10,.0f} control-steps/s = {r.steps_per_s / forward:6.3f}x native "
            f"forward ({forward:,.0f}) (target >= 0.5)"
        )
    with tempfile.TemporaryDirectory() as out:
        wall, mem = _timed_run([str(path), "--out", out])
    print(
        f"`pgsd run configs/car.toml` ({cfg.seeds} seeds x {cfg.steps} steps x 2 methods, "
        f"compile included): {wall:.1f} s (target < 300 s); peak resident memory {mem:.2f} GiB; "
        f"load average {os.getloadavg()[0]:.1f}"
    )


def section_quadruped(args) -> None:
    import jax
    import jax.numpy as jnp
    import mujoco
    import numpy as np
    from mujoco import rollout

    import pgsd_jax.envs.quadruped as quadruped
    from pgsd_jax.envs.quadruped import jump

    path = config.repo_root() / "configs" / "quadruped.toml"
    cfg = config.load(path)
    problem = experiment.build_problem(cfg)
    seeds, trials = 20, 10
    print("== quadruped (MJX jump, 7 dof, sphere contacts; native = mujoco.rollout, 2 threads) ==")
    key = jax.random.PRNGKey(0)
    starts = jax.vmap(lambda k: quadruped.sample_start(problem.params, k))(
        jax.random.split(key, seeds)
    )
    us = jnp.full((seeds,), 0.06)
    sim = jax.jit(jax.vmap(lambda s, u: quadruped.simulate(problem.params, s, u).outcome))
    start = time.perf_counter()
    jax.block_until_ready(sim(starts, us))
    first = time.perf_counter() - start
    mjx_rate = seeds / bench.best_of(lambda: sim(starts, us))
    print(f"   MJX jumps  seeds={seeds}  {mjx_rate:8.1f} trials/s  (compile {first:5.1f} s)")
    native = quadruped.load_native(cfg.env)
    times = np.asarray(problem.params.times)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    datas = [mujoco.MjData(native) for _ in range(2)]
    init, ctrl = [], []
    for s, u in zip(np.asarray(starts), np.asarray(us), strict=True):
        d = mujoco.MjData(native)
        d.qpos[:], d.qvel[:] = (np.asarray(a) for a in jump.stance(s[0], s[1], cfg.env.height))
        state = np.zeros(mujoco.mj_stateSize(native, spec))
        mujoco.mj_getState(native, d, state, spec)
        init.append(state)
        ctrl.append(np.asarray(jump.targets(cfg.env.script, s[0], u, times)))
    init, ctrl = np.array(init), np.array(ctrl)
    rollout.rollout(native, datas, init, ctrl[:, :2])
    native_rate = seeds / bench.best_of(lambda: rollout.rollout(native, datas, init, ctrl))
    print(f"native jumps  seeds={seeds}  {native_rate:8.1f} trials/s")
    print(f"ratio MJX / native trials per second at {seeds} seeds: {mjx_rate / native_rate:.3f}")
    on_native = experiment.build_problem(config.load(path, _NATIVE))
    for name, prob in [(m, problem) for m in cfg.methods] + [("pgsd", on_native)]:
        r = bench.learner_rate(prob, cfg.method[name], seeds, trials, repeats=1)
        label = name + (" (native C)" if prob is on_native else "")
        print(
            f"{label:>18} learner seeds={seeds}  {r.steps_per_s:8.1f} trials/s  "
            f"(compile {r.compile_s:5.1f} s) = {r.steps_per_s / native_rate:.3f}x native"
        )
    with tempfile.TemporaryDirectory() as out:
        wall, mem = _timed_run([str(path), "--out", out])
    print(
        f"`pgsd run configs/quadruped.toml` (20 seeds, compile included): {wall:.1f} s "
        f"(target < 600 s); peak resident memory {mem:.2f} GiB"
    )


def section_baselines(args) -> None:
    import jax

    from pgsd_jax import estimators
    from pgsd_jax.experiments.config import MethodConfig
    from pgsd_jax.learning import controllers

    cfg = config.load(config.default_config_path())
    problem = experiment.build_problem(cfg)
    seeds, steps = 20, 1000
    updates = steps // problem.H
    print(f"== baselines (arm, {seeds} seeds x {steps} steps; per update = all seeds at once) ==")
    rows = {}
    for name in ("pgsd", "exact", "reinforce", "reinforce_noreset", "finite_diff"):
        method = cfg.method[name]
        r = bench.learner_rate(problem, method, seeds, steps)
        sim = estimators.steps_per_update(method.make()[0], problem)
        rows[name] = (sim, r.seconds / updates)
        print(
            f"{name:>18}  {sim:6.0f} sim steps/update  {1e3 * r.seconds / updates:8.3f} ms/update"
            f"  (compile {r.compile_s:5.1f} s)"
        )
    sim0, t0 = rows["pgsd"]
    for name, (sim, t) in rows.items():
        print(f"ratio to PGSD  {name:>18}: sim steps {sim / sim0:6.1f}x  wall time {t / t0:6.2f}x")
    ctrl = MethodConfig("lqr", options=dict(cfg.method["lqr"].options)).make_controller()
    start = time.perf_counter()
    gains = ctrl.plan(problem, steps)
    plan_s = time.perf_counter() - start
    keys = jax.random.split(jax.random.PRNGKey(0), seeds)
    run = jax.jit(jax.vmap(lambda k: controllers.execute(problem, ctrl, gains, k, updates)))
    jax.block_until_ready(run(keys))
    best = bench.best_of(lambda: run(keys))
    print(
        f"lqr: plan (linearise {steps} steps + Riccati, compile included) {plan_s:.1f} s; "
        f"execution {1e3 * best / updates:.3f} ms per {problem.H} steps, "
        f"{best / updates / t0:.2f}x PGSD's update"
    )


def section_policy(args) -> None:
    import dataclasses

    from pgsd_jax.experiments.config import PolicyConfig

    cfg = config.load(config.default_config_path())
    seeds, steps = 1000, 200  # 40 updates: theta_hist of the network stays ~0.2 GB
    mesh = _mesh()
    print(
        f"== policy (arm, PGSD learner, {seeds} seeds x {steps} steps; per update = all seeds) =="
    )
    rows = {}
    for kind in ("linear", "residual_mlp"):
        c = dataclasses.replace(cfg, policy=PolicyConfig(kind=kind, hidden=(32, 32)))
        problem = experiment.build_problem(c)
        r = bench.learner_rate(problem, cfg.method["pgsd"], seeds, steps, mesh=mesh)
        per_update = r.seconds / (steps // problem.H)
        rows[kind] = (per_update, r.steps_per_s)
        print(
            f"{kind:>13}  {1e3 * per_update:8.3f} ms/update  {r.steps_per_s:12.0f} env-steps/s"
            f"  (compile {r.compile_s:5.1f} s)"
        )
    (t0, v0), (t1, v1) = rows["linear"], rows["residual_mlp"]
    print(
        f"ratio residual_mlp / linear: time per update {t1 / t0:.2f}x, env-steps/s {v1 / v0:.2f}x"
    )


def section_models(args) -> None:
    """Time per update of PGSD, the exact gradient and the approximate-model gradient (issue:
    approximate models) on the arm (20 seeds) and the car (10 seeds, seed by seed for the
    forward-mode learners as configs/car.toml runs its exact cell), as ratios to PGSD."""
    from pgsd_jax.experiments.config import MethodConfig

    variants = {
        "pgsd": ("pgsd", {}),
        "exact": ("exact", {}),
        "model (x1.5 mass, trace)": ("model", {"scale": {"body_mass": 1.5}}),
        "model (x1.5 mass, replay)": ("model", {"scale": {"body_mass": 1.5}, "at": "model"}),
        "model (linearized)": ("model", {"kind": "linearized"}),
    }
    for cfg_name, seeds, steps in (("arm.toml", 20, 1000), ("car.toml", 10, 250)):
        cfg = config.load(config.repo_root() / "configs" / cfg_name)
        problem = experiment.build_problem(cfg)
        updates = steps // problem.H
        print(f"== models ({cfg.task}, {seeds} seeds x {steps} steps; per update = all seeds) ==")
        rows = {}
        for label, (name, options) in variants.items():
            if cfg.task == "car" and "linearized" in label:
                continue  # the car observes deviations, not its whole state: no linearisation
            base = cfg.method["exact" if name == "model" else name]
            method = MethodConfig(name, base.alpha, base.optimizer, options, base.seed_batch)
            r = bench.learner_rate(problem, method, seeds, steps)
            rows[label] = r.seconds / updates
            print(
                f"{label:>28}  {1e3 * rows[label]:9.3f} ms/update  (compile {r.compile_s:5.1f} s)"
            )
        for label, t in rows.items():
            print(f"ratio to PGSD  {label:>28}: wall time {t / rows['pgsd']:7.2f}x")


SHARDED = """
import json, sys
from pgsd_jax.experiments import bench, config, experiment
from pgsd_jax.learning import shard
cfg = config.load(config.default_config_path())
problem = experiment.build_problem(cfg)
seeds, steps = int(sys.argv[1]), int(sys.argv[2])
rates = {str(d): bench.sharded_rate(problem, cfg.method["pgsd"], seeds, steps,
                                        shard.seed_mesh(d)) for d in (1, 2)}
rates["none"] = bench.sharded_rate(problem, cfg.method["pgsd"], seeds, steps, None)
print(json.dumps(rates))
"""


def section_sweep(args) -> None:
    import json
    import os

    from pgsd_jax.experiments.sweeps import spec  # deferred import: as this section's others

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
    import dataclasses

    import jax
    import jax.numpy as jnp

    import pgsd_jax.envs.arm as arm
    from pgsd_jax.core.rollout import rollout
    from pgsd_jax.interop import native
    from pgsd_jax.learning.learn import window_keys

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
            sys.exit(f"bench: unknown profile {name!r}; expected some of {sorted(PROFILE_RUNS)}")
        print(_profile_task(name), flush=True)


MJCF_CONFIGS = ("mjcf_arm", "mjcf_reacher", "mjcf_pusher")
CHAIN_DEPTHS = (2, 4, 5, 6, 8, 10)


def _child(argv: list[str], flags: tuple[str, ...] = ()) -> str:
    """stdout of ``bench.py ARGV`` in a fresh process with ``flags`` added to XLA_FLAGS (XLA
    flags precede jax's start)."""
    import os

    env = {**os.environ}
    env["XLA_FLAGS"] = runtime.merged_flags(env.get("XLA_FLAGS", ""), flags)
    proc = subprocess.run(
        [sys.executable, __file__, *argv], env=env, capture_output=True, text=True, check=False
    )
    if proc.returncode != 0:
        raise RuntimeError(f"bench {argv}: {proc.stderr[-2000:]}")
    return proc.stdout


def section_mjcf(args) -> None:
    import pgsd_jax.envs.mjcf as mjcf
    from pgsd_jax.envs import _mjx
    from pgsd_jax.experiments import tasks

    print("== mjcf (the generic task; learners on one device per core, seeds sharded) ==")
    for name in MJCF_CONFIGS:
        cfg = config.load(config.repo_root() / "configs" / f"{name}.toml")
        flags = tasks.xla_flags(cfg.task, cfg.env)
        depth = _mjx.tree_depth(mjcf.load_native(cfg.env))
        print(f"-- {name}: {cfg.env.xml}, tree depth {depth}, XLA flags {list(flags) or 'none'}")
        print(_child(["--only", "mjcf_model", "--model", name], flags), end="", flush=True)
    print("-- hinge chain, MJX step vmapped over 20 seeds, ms per step (default -> flag)")
    plain = _child(["--only", "mjcf_chain"]).split()
    flag = _child(["--only", "mjcf_chain"], ("--xla_cpu_use_fusion_emitters=false",)).split()
    for depth, a, b in zip(CHAIN_DEPTHS, map(float, plain), map(float, flag), strict=True):
        print(f"depth {depth:2d}: {a:10.2f} -> {b:7.2f} ms  ({a / b:.1f}x)")


def section_mjcf_model(args) -> None:
    """One MJCF config (``--model``), in the process section_mjcf starts for it."""
    import pgsd_jax.envs.mjcf as mjcf

    cfg = config.load(config.repo_root() / "configs" / f"{args.model}.toml")
    mesh = _mesh()
    problem = experiment.build_problem(cfg)
    mj_model = mjcf.load_native(cfg.env)
    method = cfg.method["pgsd"]
    rates = {}
    for seeds, steps in ((20, 2000), (1000, 200)):
        native = bench.native_rate(mj_model, seeds, steps)
        r = bench.learner_rate(problem, method, seeds, steps, repeats=2, mesh=mesh)
        rates[seeds] = r.steps_per_s
        print(
            f"pgsd learner seeds={seeds:5d} {r.steps_per_s:12,.0f} env-steps/s (compile "
            f"{r.compile_s:5.1f} s) = {r.steps_per_s / native:6.3f}x native forward "
            f"({native:,.0f} steps/s)"
        )
    # time per step only: the step size does not matter (PGSD's where the config has none)
    exact = cfg.method.get("exact") or dataclasses.replace(method, name="exact", options={})
    # Both on native MuJoCo C first (the exact gradient's Jacobians by finite differences of
    # MuJoCo C): MJX's forward-mode learner stalled on the Pusher here (docs/tasks/mjcf.md).
    on_native = experiment.build_problem(
        config.load(config.repo_root() / "configs" / f"{args.model}.toml", ("env.backend=native",))
    )
    pg = bench.learner_rate(on_native, method, 20, 200, repeats=2)
    ex = bench.learner_rate(on_native, exact, 20, 200, repeats=2)
    print(
        f"on native C, seeds=20: pgsd {pg.steps_per_s:,.0f}, exact {ex.steps_per_s:,.0f} "
        f"env-steps/s: exact time per step {pg.steps_per_s / ex.steps_per_s:.1f}x PGSD's"
    )
    ex = bench.learner_rate(problem, exact, 20, 200, repeats=1, mesh=mesh)
    print(
        f"exact learner seeds=   20 {ex.steps_per_s:12,.0f} env-steps/s (compile "
        f"{ex.compile_s:5.1f} s): time per step {rates[20] / ex.steps_per_s:.1f}x PGSD's"
    )


def section_mjcf_chain(args) -> None:
    """ms per vmapped (20) MJX step of a hinge chain at each CHAIN_DEPTHS, one per line."""
    import jax
    import mujoco

    from pgsd_jax.envs import _mjx

    mjx = _mjx.mjx()
    for n in CHAIN_DEPTHS:
        bodies = "".join(
            f"<body pos='0 0 -0.2'><joint name='j{i}' axis='0 1 0'/>"
            "<geom type='capsule' fromto='0 0 0 0 0 -0.2' size='0.02'/>"
            for i in range(n)
        )
        xml = (
            "<mujoco><option><flag contact='disable'/></option><worldbody>"
            f"{bodies}{'</body>' * n}</worldbody></mujoco>"
        )
        model = mjx.put_model(mujoco.MjModel.from_xml_string(xml))
        data = jax.tree.map(lambda a: jax.numpy.stack([a] * 20), mjx.make_data(model))
        step = jax.jit(jax.vmap(functools.partial(mjx.step, model)))
        data = jax.block_until_ready(step(data))
        reps = 3 if n >= 8 else 20

        def many(data=data, step=step, reps=reps):
            for _ in range(reps):
                data = step(data)
            return data

        print(f"{bench.best_of(many, 2) / reps * 1e3:.3f}")


EMITTER_RUNS = {  # task: (config, ((seeds, steps), ...)); the learners are the config's methods
    "arm": ("arm.toml", ((20, 2000), (1000, 500))),
    "car": ("car.toml", ((10, 500),)),
    "quadruped": ("quadruped.toml", ((20, 10),)),
}


def section_emitters(args) -> None:
    """Each task's learners with and without NO_FUSION_EMITTERS, each run in a fresh process
    (an XLA flag precedes jax's start), alternated so that the machine's drift falls on both."""
    from pgsd_jax.envs import _mjx

    flag = (_mjx.NO_FUSION_EMITTERS,)
    print(f"== emitters (one process per run; learners sharded as under `pgsd run`; {flag[0]}) ==")
    for task in args.emitters.split(","):
        if task not in EMITTER_RUNS:
            sys.exit(f"bench: unknown task {task!r}; expected some of {sorted(EMITTER_RUNS)}")
        runs = {(): [], flag: []}
        for r in range(args.rounds):
            for flags in ((), flag) if r % 2 == 0 else (flag, ()):
                out = _child(["--only", "emitters_task", "--model", task], flags)
                runs[flags].append([line.split() for line in out.splitlines()])
        print(f"-- {task} (rounds: {args.rounds}; default -> flag, means over rounds)")
        for i, row in enumerate(runs[()][0]):
            (r0, c0), (r1, c1) = (_mean_row(runs[f], i) for f in ((), flag))
            print(
                f"{' '.join(row[:2]):>20}: {r0:12,.1f} -> {r1:12,.1f} env-steps/s "
                f"({r1 / r0:.2f}x), compile {c0:5.1f} -> {c1:5.1f} s ({c1 / c0:.2f}x)"
            )


def _mean_row(runs, i: int) -> tuple[float, float]:
    """(rate, compile s) of line ``i`` averaged over ``runs`` (each a list of split lines)."""
    return tuple(sum(float(run[i][col]) for run in runs) / len(runs) for col in (2, 3))


def section_emitters_task(args) -> None:
    """One EMITTER_RUNS task (``--model``), in a process section_emitters starts: a line
    ``method seeds=N rate compile_s`` per learner and size."""
    path, sizes = EMITTER_RUNS[args.model]
    cfg = config.load(config.repo_root() / "configs" / path)
    problem, mesh = experiment.build_problem(cfg), _mesh()
    for seeds, steps in sizes:
        for name in cfg.methods:
            r = bench.learner_rate(problem, cfg.method[name], seeds, steps, 2, mesh=mesh)
            print(f"{name} seeds={seeds} {r.steps_per_s:.3f} {r.compile_s:.3f}", flush=True)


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
    import os

    import jax

    from pgsd_jax.experiments import tasks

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


def section_peers(args) -> None:
    """brax's trainers' env-steps/s beside the PGSD learner's on the arm and the car (one seed
    each, small budgets: a rate, not a result)."""
    import jax

    from pgsd_jax.experiments.procedures.peers_brax import BRAX, TRAINERS

    print("== peers (one seed each; brax: training/sps of the last epoch; PGSD: steady call) ==")
    runs = (  # name, config, budgets (ARS, PPO linear, PPO MLP)
        ("arm", config.default_config_path(), (160_000, 102_400, 51_200)),
        ("car", config.repo_root() / "configs" / "car.toml", (134_400, 102_400, 51_200)),
    )
    for name, path, (ars_n, ppo_n, mlp_n) in runs:
        cfg = config.load(path, ('methods=["pgsd"]',))
        problem = experiment.build_problem(cfg)
        episode = experiment.eval_steps(cfg)
        keys = jax.random.split(jax.random.PRNGKey(1), 4)
        pgsd = bench.learner_rate(problem, cfg.method["pgsd"], 1, cfg.steps, repeats=2)
        rates = {"pgsd": pgsd.steps_per_s}
        # 4 training epochs: the first holds the compile, the last is steady
        shared = dict(eval_keys=keys, episode_length=episode, num_evals=5)
        # the comparison's fixed settings (pgsd peers)
        trainers = tuple(
            (label, TRAINERS[BRAX[method].trainer], n, BRAX[method].fixed)
            for label, method, n in (("ars", "ars", ars_n), ("ppo linear", "ppo_linear", ppo_n),
                                     ("ppo mlp", "ppo_mlp", mlp_n))
        )  # fmt: skip
        for label, train, n, kw in trainers:
            run = train(problem, 0, n, **shared, **kw)
            sps = [m["training/sps"] for m in run.metrics if "training/sps" in m]
            rates[label] = float(sps[-1]) if sps else float("nan")
        line = "  ".join(f"{k} {v:9,.0f} ({v / rates['pgsd']:5.2f}x)" for k, v in rates.items())
        print(f"{name:>4} env-steps/s (ratio to PGSD's): {line}")


SECTIONS = {
    "arm": section_arm,
    "baselines": section_baselines,
    "car": section_car,
    "quadruped": section_quadruped,
    "sweep": section_sweep,
    "profile": section_profile,
    "policy": section_policy,
    "mjcf": section_mjcf,
    "models": section_models,
    "emitters": section_emitters,
}
# Named only: the gpu section is for a lent accelerator, peers needs brax (the [peers] extra),
# the child sections run in the processes section_mjcf and section_emitters start.
NAMED_SECTIONS = {"gpu": section_gpu, "peers": section_peers}
CHILD_SECTIONS = {
    "mjcf_model": section_mjcf_model,
    "mjcf_chain": section_mjcf_chain,
    "emitters_task": section_emitters_task,
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--only", help=f"comma-separated sections of {sorted({**SECTIONS, **NAMED_SECTIONS})}"
    )
    parser.add_argument(
        "--profile",
        default="arm,arm_jax,car,car_native,quadruped",
        help=f"tasks of the profile section, of {sorted(PROFILE_RUNS)}",
    )
    parser.add_argument("--model", help="the config of the mjcf_model, emitters_task children")
    parser.add_argument(
        "--emitters", default="arm,car,quadruped", help="tasks of the emitters section"
    )
    parser.add_argument(
        "--rounds", type=int, default=2, help="emitters: runs per setting, alternated"
    )
    parser.add_argument(
        "--gpu-seeds", default="1000,10000,100000", help="seed counts of the gpu section"
    )
    parser.add_argument(
        "--gpu-max-seeds",
        type=int,
        default=4_000_000,
        help="the gpu section's memory search stops here",
    )
    args = parser.parse_args()
    # One host device per core, as under `pgsd run`; no compilation cache (compile times are
    # part of what is measured).
    runtime.setup(cache=False)
    chosen = args.only.split(",") if args.only else list(SECTIONS)
    for name in chosen:
        every = {**SECTIONS, **NAMED_SECTIONS, **CHILD_SECTIONS}
        if name not in every:
            known = sorted({**SECTIONS, **NAMED_SECTIONS})
            sys.exit(f"bench: unknown section {name!r}; expected some of {known}")
        every[name](args)


if __name__ == "__main__":
    main()
