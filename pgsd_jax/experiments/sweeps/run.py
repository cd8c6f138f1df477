"""Running a sweep (:mod:`pgsd_jax.experiments.sweeps.spec`) into its store
(:mod:`pgsd_jax.experiments.sweeps.store`), cell by cell, resumably.

Each cell is one chunked ``jit(vmap(...))`` over its seeds
(:func:`pgsd_jax.experiments.experiment.learn`) with the seed axis sharded over the devices
(:mod:`pgsd_jax.learning.shard`). A cell whose file is in the store is skipped; an interrupted
run leaves every finished cell and loses only the cell in flight. Under ``jax.distributed`` with
P processes, ``split="seeds"`` runs every cell on all devices of all processes and has process
j % P write the j-th pending cell; ``split="cells"`` gives process r the pending cells r, r + P,
... to run on its own devices (no collective inside a cell).
"""

from __future__ import annotations

import dataclasses
import functools
import os
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import jax
import numpy as np
from jax.experimental import multihost_utils

from pgsd_jax import envs
from pgsd_jax.core.problem import Problem
from pgsd_jax.experiments import config, experiment, provenance
from pgsd_jax.experiments.config import ExperimentConfig
from pgsd_jax.experiments.procedures import step_choice, tune
from pgsd_jax.experiments.sweeps.spec import Cell, Sweep, SweepOptions
from pgsd_jax.experiments.sweeps.store import Store, done_record
from pgsd_jax.learning import shard


class Interrupted(KeyboardInterrupt):
    """Raised by the SIGTERM handler of ``pgsd sweep`` so that cleanup runs."""


@dataclass
class SweepRun:
    """What a run of a sweep did."""

    total: int = 0
    skipped: int = 0
    ran: list[str] = field(default_factory=list)
    """The cells this process ran and wrote (under jax.distributed, its share of them)."""
    finished: int = 0
    """Cells of the sweep finished in the store at the end, by any process."""
    failed: list[str] = field(default_factory=list)
    wall_s: float = 0.0


@functools.lru_cache(maxsize=16)
def base_problem(task: str, env) -> Problem:
    """The task's default problem for ``env``, built once per process: every problem of one
    (task, env) shares its task and cost functions (static parts of the Problem pytree), so
    functions compiled for one cell are reused by the next, and by later sweeps in-process."""
    return envs.load(task).build(env)


class Problems:
    """Built problems, shared by the cells whose task, env, problem and steps agree."""

    def __init__(self):
        self._built = {}

    def __call__(self, cfg: ExperimentConfig):
        key = (cfg.task, cfg.env, cfg.problem, cfg.steps)
        if key not in self._built:
            base = base_problem(cfg.task, cfg.env)
            self._built[key] = experiment.build_problem(cfg, base)
        return self._built[key]


def compute_cell(cell: Cell, problem, mesh=None, progress=None, options=None):
    """(arrays, meta) of one cell: its method's arrays as in results.npz, plus the PD
    reference arrays when ``options.evaluate``."""
    cfg = cell.config
    start = time.perf_counter()
    tuned, run_cfg = None, cfg
    options = SweepOptions() if options is None else options
    if options.tune and not config.is_controller(cell.method):
        run_cfg, tuned = tuned_config(cfg, cell.method, options.tune_seeds)
    arrays = experiment.reference_arrays(cfg, problem, mesh) if options.evaluate else {}
    got, learn_s, bad, _ = experiment.method_arrays(
        run_cfg,
        problem,
        cell.method,
        progress,
        mesh,
        full=options.full,
        evaluation=options.evaluate,
    )
    arrays.update(got)
    meta = {
        "config": cfg.to_dict(),  # the cell as hashed; a tuned step size is in "tune"
        "arrays": options.identity(),
        "name": cell.name,
        "axes": cell.axes,
        "wall_s": round(time.perf_counter() - start, 3),
        "learn_s": round(learn_s, 3),
        "seeds": cfg.seeds,
        "diverged": len(bad),
        "diverged_seeds": bad,
        "devices": 1 if mesh is None else int(mesh.devices.size),
        "processes": jax.process_count(),
    }
    if tuned is not None:
        meta["tune"] = tuned
    return arrays, meta


def tuned_config(cfg: ExperimentConfig, method: str, seeds: int) -> tuple[ExperimentConfig, dict]:
    """(cfg with ``method``'s step size chosen by :func:`pgsd_jax.experiments.procedures.tune.tune`
    with
    its command's defaults, a record of the choice and its cost)."""
    alpha0 = cfg.method[method].alpha
    res = tune.tune(cfg, method, {}, seeds, range(-3, 4), 2, cfg.seed + tune.TUNE_SEED_OFFSET)
    chosen = dataclasses.replace(cfg.method[method], alpha=float(res["alpha"]))
    cfg = dataclasses.replace(cfg, method={**cfg.method, method: chosen})
    stable, first_bad = res["edges"][0][1:]
    record = {
        "alpha0": alpha0,
        "alpha": float(res["alpha"]),
        "score": float(res["score"]),
        "stable_up_to": stable,
        "first_unstable": first_bad,
        "rule": step_choice.describe_rule(res["rule"], res["margin"]),
        "validation": [list(v) for v in res["validation"]],  # (alpha, unstable, mean cost)
        "cost": {k: float(v) for k, v in res["cost"].items()},
    }
    return cfg, record


def run_sweep(
    sweep: Sweep,
    out: str | Path,
    *,
    mesh=None,
    split: str = "seeds",
    progress=None,
    compute=compute_cell,
) -> SweepRun:
    """Run every unfinished cell of ``sweep`` into the store at ``out``.

    mesh: the devices of a cell's seed axis (default: all devices of all processes for split
    'seeds', this process's devices for 'cells'). progress (process 0 only; None: silent): an object
    with ``begin(index, total, cell)``, returning a per-chunk callback ``done -> None`` or
    None, and ``end(status, wall_s, diverged)`` (``pgsd_jax.cli.sweep.Bar`` prints them). A cell
    that raises is logged as failed and the others still run; an interrupt
    (SIGINT, or SIGTERM under ``pgsd sweep``) logs the running cell as interrupted and
    re-raises. Bad configs raise ValueError before anything is computed."""
    if split not in ("seeds", "cells"):
        raise ValueError(f"split: expected 'seeds' or 'cells', got {split!r}")
    start = time.perf_counter()
    store = Store(out)
    nproc, rank = jax.process_count(), jax.process_index()
    problems = Problems()
    for cell in sweep.cells:  # every problem builds (shapes checked) before anything runs
        problems(cell.config)
    if rank == 0:
        store.clean_temporary()
    kept = sweep.options.identity()  # which arrays the cell files hold (and how tuned)
    finished = np.array([store.finished(c.hash, c.config.to_dict(), kept) for c in sweep.cells])
    if nproc > 1:  # one view of what is done, so every process walks the same cells
        finished = np.asarray(multihost_utils.broadcast_one_to_all(finished), bool)
    if rank == 0:
        _recover_index(store, [c for c, f in zip(sweep.cells, finished, strict=True) if f])
    pending = [c for c, f in zip(sweep.cells, finished, strict=True) if not f]
    if split == "cells":
        mine = [(c, True) for c in pending[rank::nproc]]
        mesh = mesh or shard.seed_mesh(jax.local_devices())
    else:
        mine = [(c, j % nproc == rank) for j, c in enumerate(pending)]
        mesh = mesh or shard.seed_mesh()
    summary = SweepRun(total=len(sweep.cells), skipped=int(finished.sum()))
    bar = progress if (progress is not None and rank == 0) else _Silent()
    stamp = {"versions": provenance.versions(), "git_commit": provenance.git_commit()}
    in_flight = None
    try:
        for j, (cell, writes) in enumerate(mine):
            head = {"hash": cell.hash, "name": cell.name, "pid": os.getpid(), "process": rank}
            if writes:
                store.log({**head, "status": "running", "axes": cell.axes})
            in_flight, t0 = (head if writes else None), time.perf_counter()
            chunks = bar.begin(j, len(mine), cell)
            try:
                arrays, meta = compute(cell, problems(cell.config), mesh, chunks, sweep.options)
            except Exception as err:  # a failing cell is logged; the sweep goes on
                if writes:
                    store.log({**head, "status": "failed", "error": _error(err)})
                in_flight = None
                bar.end(f"failed ({type(err).__name__}: {err})", time.perf_counter() - t0)
                summary.failed.append(cell.name)
                continue
            meta = {**meta, **stamp}
            if writes:
                store.write(cell.hash, arrays, meta)
                store.log(
                    done_record(
                        cell.hash, cell.name, cell.axes, meta, pid=head["pid"], process=rank
                    )
                )
                summary.ran.append(cell.name)
            in_flight = None
            bar.end("done", meta["wall_s"], meta["diverged"])
    except KeyboardInterrupt:
        if in_flight is not None:  # the cell's file is either absent or complete
            store.log({**in_flight, "status": "interrupted"})
            bar.end("interrupted", time.perf_counter() - t0)
        raise
    if nproc > 1:
        multihost_utils.sync_global_devices("pgsd sweep: all cells written")
    summary.finished = sum(store.finished(c.hash, c.config.to_dict(), kept) for c in sweep.cells)
    summary.wall_s = time.perf_counter() - start
    return summary


class _Silent:
    """The progress of a sweep run without one."""

    def begin(self, index: int, total: int, cell: Cell):
        return None

    def end(self, status: str, wall: float, diverged: int = 0) -> None:
        pass


def _recover_index(store: Store, finished: list[Cell]) -> None:
    """A done line for every finished cell whose line is missing (killed after its write)."""
    logged = store.done()
    for cell in finished:
        if cell.hash not in logged:
            meta = store.meta(cell.hash)
            store.log(done_record(cell.hash, cell.name, cell.axes, meta, recovered=True))


def _error(err: BaseException) -> str:
    return "".join(traceback.format_exception_only(type(err), err)).strip()[-2000:]
