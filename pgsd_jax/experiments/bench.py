"""Measuring throughput: the learner after compilation, native MuJoCo forward-only rollouts.

Benchmarks print ratios measured side by side in one run (this machine is shared and noisy);
nothing here asserts a speed. ``scripts/bench.py`` is the entry point.
"""

from __future__ import annotations

import os
import subprocess
import time
from typing import NamedTuple

import jax
import mujoco
import numpy as np
from mujoco import rollout

from pgsd_jax.core.problem import Problem
from pgsd_jax.experiments import experiment
from pgsd_jax.experiments.sweeps.run import compute_cell
from pgsd_jax.experiments.sweeps.spec import SweepOptions
from pgsd_jax.experiments.sweeps.store import Store, done_record
from pgsd_jax.learning import shard
from pgsd_jax.learning.learn import make_learner
from pgsd_jax.learning.seeds import over_seeds


class Rate(NamedTuple):
    """steps_per_s: simulator (env) steps per second after compilation; compile_s: first call
    minus a steady call; seconds: the timed call."""

    steps_per_s: float
    compile_s: float
    seconds: float


def best_of(fn, repeats: int = 3) -> float:
    """The fastest of ``repeats`` timed calls of ``fn`` (blocking on its result)."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - start)
    return min(times)


def learner_rate(
    problem: Problem, method, seeds: int, steps: int, repeats: int = 3, mesh=None
) -> Rate:
    """Env-steps/s of the full learner (execute, estimate, update) for ``method`` (a
    MethodConfig, its seed_batch honoured) at ``seeds`` seeds, ``steps`` steps per seed, as one
    jitted call; with ``mesh``, the seeds sharded over its devices."""

    estimator, optimizer = method.make()
    learner = make_learner(estimator, optimizer, steps // problem.H)
    run = jax.jit(over_seeds(learner.run, method.seed_batch, mesh))
    keys = jax.random.split(jax.random.PRNGKey(0), seeds)
    if mesh is not None:
        keys, problem = shard.put(mesh, keys), shard.replicate(mesh, problem)
    start = time.perf_counter()
    jax.block_until_ready(run(keys, problem))
    first = time.perf_counter() - start
    best = best_of(lambda: run(keys, problem), repeats)
    return Rate(seeds * (steps // problem.H) * problem.H / best, first - best, best)


def native_rate(mj_model, batch: int, steps: int, threads: int = 2, repeats: int = 3) -> float:
    """Forward-only steps/s of native MuJoCo C (``mujoco.rollout``, open loop, ``threads``
    threads) for ``batch`` rollouts of ``steps`` steps with random controls."""

    datas = [mujoco.MjData(mj_model) for _ in range(threads)]
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    state = np.zeros(mujoco.mj_stateSize(mj_model, spec))
    mujoco.mj_getState(mj_model, datas[0], state, spec)
    init = np.tile(state, (batch, 1))
    ctrl = np.random.default_rng(0).normal(size=(batch, steps, mj_model.nu)) * 0.1
    rollout.rollout(mj_model, datas, init, ctrl[:, :2])  # warm up the thread pool
    best = best_of(lambda: rollout.rollout(mj_model, datas, init, ctrl), repeats)
    return batch * steps / best


def run_command(argv: list[str], env: dict | None = None) -> tuple[float, float]:
    """Run a command to completion (stdout discarded). Returns (wall seconds, its own peak
    resident memory in GiB, from the kernel's accounting of that child alone)."""

    start = time.perf_counter()
    proc = subprocess.Popen(argv, env=env, stdout=subprocess.DEVNULL)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - start
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        raise subprocess.CalledProcessError(proc.returncode, argv)
    return wall, usage.ru_maxrss / 2**20


def sharded_rate(problem: Problem, method, seeds: int, steps: int, mesh, repeats: int = 2):
    """Env-steps/s of ``experiment.learn`` (the sweep's path: chunks, seeds sharded over
    ``mesh``, or on one device when None) after a first, compiling call."""

    keys = jax.random.split(jax.random.PRNGKey(0), seeds)
    experiment.learn(problem, method, keys, steps, mesh=mesh)  # compile
    best = min(experiment.learn(problem, method, keys, steps, mesh=mesh)[1] for _ in range(repeats))
    return seeds * steps / best


class Overhead(NamedTuple):
    """Seconds per cell: compute (one jitted call of the whole run, no chunks, no progress),
    chunked (learn's chunks with the progress bar drawn), store (cell file and index line);
    the first two also as CPU seconds of this process (all its threads), which other jobs on a
    shared machine disturb less than wall time."""

    compute: float
    chunked: float
    store: float
    compute_cpu: float
    chunked_cpu: float

    @property
    def percent(self) -> float:
        return 100 * (self.chunked - self.compute + self.store) / self.compute

    @property
    def percent_cpu(self) -> float:
        return 100 * (self.chunked_cpu - self.compute_cpu + self.store) / self.compute_cpu


def cell_overhead(cell, problem, out_dir, progress, repeats: int = 5) -> Overhead:
    """The store's and the progress reporting's cost for one sweep cell (after compilation),
    against the same learning run as a single jitted call. ``progress``: the sweep progress
    object to measure (``begin(index, total, cell)`` -> per-chunk callback), e.g. the CLI's
    bar drawing into a string buffer."""

    cfg = cell.config
    method = cfg.method[cell.method]
    keys = experiment.seed_keys(cfg)
    estimator, optimizer = method.make()
    learner = make_learner(estimator, optimizer, cfg.steps // problem.H)
    run = jax.jit(jax.vmap(learner.run, in_axes=(0, None)))
    keys = jax.device_put(keys, jax.local_devices()[0])
    jax.block_until_ready(run(keys, problem))  # compile both
    experiment.learn(problem, method, keys, cfg.steps, progress.begin(0, 1, cell))
    compute, chunked, compute_cpu, chunked_cpu = [], [], [], []
    for _ in range(repeats):  # interleaved, so that a burst of load hits both alike
        start, cpu = time.perf_counter(), time.process_time()
        jax.device_get(run(keys, problem))
        compute.append(time.perf_counter() - start)
        compute_cpu.append(time.process_time() - cpu)
        cpu = time.process_time()
        chunked.append(
            experiment.learn(problem, method, keys, cfg.steps, progress.begin(0, 1, cell))[1]
        )
        chunked_cpu.append(time.process_time() - cpu)
    arrays, meta = compute_cell(cell, problem, options=SweepOptions(evaluate=False))
    store = Store(out_dir)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        store.write(cell.hash, arrays, meta)
        store.log(done_record(cell.hash, cell.name, cell.axes, meta))
        times.append(time.perf_counter() - start)
    return Overhead(min(compute), min(chunked), min(times), min(compute_cpu), min(chunked_cpu))
