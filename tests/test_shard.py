"""Seeds sharded over devices give bit-identical results (and seed batches the same results to
float rounding), checked on the linear system: sharding is task-independent code (the MJX arm's
agreement with its hand-written JAX twin is tests/test_arm.py's); two jax.distributed processes
on localhost give the same store as one process.

XLA flags (two forced host devices) must be set before jax is imported, so each check runs in a
subprocess; the assertions are made here on what the subprocess wrote."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from conftest import JOBS, background

ROOT = Path(__file__).resolve().parent.parent
TWO_DEVICES = "--xla_force_host_platform_device_count=2"
ONE_DEVICE = "--xla_force_host_platform_device_count=1"


def _with(devices: str) -> str:
    """The tests' XLA flags (tests/conftest.py: opt level, emitters) and a device count."""
    return f"{os.environ.get('XLA_FLAGS', '')} {devices}".strip()


def _job(code: str, xla_flags: str = TWO_DEVICES):
    """A background job (tests/conftest.py) running ``code``, which writes OUT (out.json in the
    job's directory)."""

    def make(directory: Path):
        env = {**os.environ, "PYTHONPATH": str(ROOT), "XLA_FLAGS": _with(xla_flags)}
        script = textwrap.dedent(code).replace("OUT", repr(str(directory / "out.json")))
        return [([sys.executable, "-c", script], {"env": env})]

    return make


def _run(key: str, code: str, xla_flags: str = TWO_DEVICES, timeout=600) -> dict:
    (proc,) = JOBS.result(key, _job(code, xla_flags), timeout=timeout)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads((JOBS.dir(key) / "out.json").read_text())


SHARDED = """
import dataclasses, json, jax, numpy as np
from pgsd_jax.experiments import config
from pgsd_jax.experiments import experiment
from pgsd_jax.learning import evaluation, shard

compiles = []
jax.monitoring.register_event_duration_secs_listener(
    lambda name, secs, **kw: compiles.append(name)
    if name == "/jax/core/compile/backend_compile_duration" else None
)
out = {"devices": len(jax.devices())}
raw = {"task": "linear", "seeds": 5, "steps": 60, "methods": ["pgsd", "exact"],
       "method": {"pgsd": {"alpha": 0.05}, "exact": {"alpha": 0.05}}}
cfg = config.from_dict(raw)
problem = experiment.build_problem(cfg)
refs = {}
for name in cfg.methods:
    ref, _ = experiment.learn(problem, cfg.method[name], experiment.seed_keys(cfg), cfg.steps)
    refs[name] = ref
    mesh = shard.seed_mesh(2)
    before = len(compiles)
    got, _ = experiment.learn(
        problem, cfg.method[name], experiment.seed_keys(cfg), cfg.steps, mesh=mesh
    )
    same = all(
        np.array_equal(a, b, equal_nan=True)
        for a, b in zip(jax.tree.leaves(ref), jax.tree.leaves(got), strict=True)
    )
    moved = float(np.abs(got.theta - np.asarray(problem.theta0)).max())
    per_seed = [not np.array_equal(got.cost[0], got.cost[i]) for i in range(1, cfg.seeds)]
    out[f"linear {name} 2"] = {
        "identical": same, "compiles": len(compiles) - before,
        "shapes": [list(np.shape(x)) for x in jax.tree.leaves(got)],
        "ref_shapes": [list(np.shape(x)) for x in jax.tree.leaves(ref)],
        "finite": bool(np.isfinite(got.cost).all()), "moved": moved, "seeds_differ": all(per_seed),
    }
# Seeds mapped in batches (method.seed_batch, for contact models) instead of one vmap,
# alone and per device: the same values to float rounding.
for d in (None, 2):
    mesh = None if d is None else shard.seed_mesh(d)
    method = dataclasses.replace(cfg.method["exact"], seed_batch=2)
    got, _ = experiment.learn(problem, method, experiment.seed_keys(cfg), cfg.steps, mesh=mesh)
    out[f"linear seed_batch {d}"] = float(np.max(np.abs(got.theta - refs["exact"].theta)))
# The evaluation runs (also vmapped over seeds) shard the same way.
theta = np.broadcast_to(problem.theta0, (cfg.seeds,) + problem.theta0.shape)
a = evaluation.evaluate_seeds(problem, theta, experiment.eval_keys(cfg), 20)
mesh = shard.seed_mesh(2)
b = evaluation.evaluate_seeds(problem, theta, experiment.eval_keys(cfg), 20, mesh)
out["linear evaluate"] = all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
# Native MuJoCo's step is a host callback XLA cannot split: each device must call it with its
# own seeds (5 seeds padded to 6: 3 per call), not with all of them on every device.
from pgsd_jax.interop import native

batches, pool_call = [], native._Pool.__call__
native._Pool.__call__ = lambda pool, x, c: batches.append(len(x)) or pool_call(pool, x, c)
cfg = config.load(config.default_config_path(),
                  ("env.backend=native", 'methods=["pgsd"]', "seeds=5", "steps=40"))
problem = experiment.build_problem(cfg)
for d in (None, 2):
    mesh = None if d is None else shard.seed_mesh(d)
    batches.clear()
    got, _ = experiment.learn(
        problem, cfg.method["pgsd"], experiment.seed_keys(cfg), cfg.steps, mesh=mesh
    )
    theta = np.broadcast_to(problem.theta0, (cfg.seeds,) + problem.theta0.shape)
    cost, _ = evaluation.evaluate_seeds(problem, theta, experiment.eval_keys(cfg), 20, mesh)
    out[f"native arm {d}"] = {
        "leaves": [np.asarray(x).tolist() for x in jax.tree.leaves(got)],
        "cost": cost.tolist(), "batches": sorted(set(batches)), "calls": len(batches),
    }
json.dump(out, open(OUT, "w"))
"""


@pytest.mark.slow
@background(lambda items: JOBS.submit("sharded", _job(SHARDED)))
def test_seeds_sharded_over_two_devices_are_bit_identical_to_one_device():
    out = _run("sharded", SHARDED)
    assert out.pop("devices") == 2
    assert out.pop("linear evaluate")
    for d in ("None", "2"):
        assert out.pop(f"linear seed_batch {d}") < 1e-6, d
    one, two = out.pop("native arm None"), out.pop("native arm 2")
    assert one["batches"] == [5] and two["batches"] == [3], (one["batches"], two["batches"])
    # as many calls per device as one device makes in all (each device steps its own seeds)
    assert two["calls"] == 2 * one["calls"] > 0
    assert two["leaves"] == one["leaves"] and two["cost"] == one["cost"]
    assert np.isfinite(one["cost"]).all()
    assert sorted(out) == ["linear exact 2", "linear pgsd 2"]
    for key, r in out.items():
        # 5 seeds on 2 devices are padded to 6; the padding is dropped.
        assert r["identical"], key
        assert r["shapes"] == r["ref_shapes"], key
        assert r["finite"], key
        # Not trivially identical: the parameters learned, and every seed differs from seed 0
        # (a device computing one seed for all, or seeds swapped, would not be bit-identical).
        assert r["moved"] > 1e-3 and r["seeds_differ"], (key, r)
        # One compile of init and one of advance, however many chunks (the chunks' inputs and
        # outputs keep one sharding).
        assert r["compiles"] == 2, (key, r["compiles"])


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


SWEEP_TOML = """
[base]
task = "linear"
seeds = 5
steps = 40
[base.method.pgsd]
alpha = 0.05
[axes]
method = ["pgsd"]
noise_std = [0.05, 0.1, 0.2]
"""


def _store_arrays(root: Path) -> dict:
    from pgsd_jax.experiments.sweeps.store import Store

    store = Store(root)
    out = {}
    for p in sorted((root / "cells").glob("*.npz")):
        arrays, meta = store.load(p.stem)
        out[p.stem] = (arrays, meta)
    return out


def _sweep_env() -> dict:
    # One CPU device per process (the pgsd command would otherwise give each process one per
    # core), so that 'seeds' spans exactly the two processes' devices.
    # The session's compilation cache (tests/conftest.py): the cells' programs are the one
    # process's.
    return {**os.environ, "PYTHONPATH": str(ROOT), "XLA_FLAGS": _with(ONE_DEVICE)}


def _sweep_cmd(sweep_file: Path) -> list[str]:
    return [sys.executable, "-m", "pgsd_jax.cli", "sweep", str(sweep_file), "--quiet"]


@pytest.fixture(scope="module")
def one_process(tmp_path_factory):
    """(sweep file, environment, the store of the sweep run by one process): the reference of
    both splits, run here through the command's own entry point (this process has one device
    and the tests' XLA flags, as the subprocesses below)."""
    from pgsd_jax import cli

    root = tmp_path_factory.mktemp("one_process")
    sweep_file = root / "sweep.toml"
    sweep_file.write_text(SWEEP_TOML)
    assert cli.main(["sweep", str(sweep_file), "--quiet", "--out", str(root / "one")]) == 0
    return sweep_file, _sweep_env(), _store_arrays(root / "one")


@pytest.mark.slow
@pytest.mark.parametrize("split", ["seeds", "cells"])
def test_two_distributed_processes_on_localhost_equal_one_process(one_process, tmp_path, split):
    sweep_file, env, single = one_process
    coordinator = f"localhost:{_free_port()}"
    procs = [
        subprocess.Popen(
            _sweep_cmd(sweep_file)
            + ["--out", str(tmp_path / "two"), "--split", split, "--coordinator", coordinator]
            + ["--num-processes", "2", "--process-id", str(i)],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for i in range(2)
    ]
    outputs = [p.communicate(timeout=600) for p in procs]
    for p, (_, stderr) in zip(procs, outputs, strict=True):
        assert p.returncode == 0, stderr[-3000:]
    assert "3 cells: 0 already done, 3 run now" in outputs[0][0]
    two = _store_arrays(tmp_path / "two")
    assert sorted(two) == sorted(single) and len(single) == 3
    for h, (arrays, meta) in two.items():
        ref_arrays, ref_meta = single[h]
        assert arrays.keys() == ref_arrays.keys()
        for k in arrays:
            np.testing.assert_array_equal(arrays[k], ref_arrays[k], err_msg=f"{h} {k}")
        assert meta["processes"] == 2 and ref_meta["processes"] == 1
        # 'seeds': each cell over both processes' devices; 'cells': each on one process's.
        assert meta["devices"] == (2 if split == "seeds" else 1)
    writers = {
        json.loads(line)["process"]
        for line in (tmp_path / "two" / "index.jsonl").read_text().splitlines()
        if json.loads(line)["status"] == "done"
    }
    assert writers == {0, 1}  # the cells were divided among the processes
