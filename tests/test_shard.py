"""Seeds sharded over devices give bit-identical results (and the other performance settings,
the JAX arm and seed batches, the same results to float rounding); two jax.distributed
processes on localhost give the same store as one process.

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

ROOT = Path(__file__).resolve().parent.parent
TWO_DEVICES = "--xla_force_host_platform_device_count=2"
ONE_DEVICE = "--xla_force_host_platform_device_count=1"


def _run(code: str, tmp_path: Path, xla_flags: str = TWO_DEVICES, timeout=600) -> dict:
    out = tmp_path / "out.json"
    env = {**os.environ, "PYTHONPATH": str(ROOT), "XLA_FLAGS": xla_flags}
    script = textwrap.dedent(code).replace("OUT", repr(str(out)))
    proc = subprocess.run(
        [sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=timeout
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(out.read_text())


SHARDED = """
import dataclasses, json, jax, numpy as np
from pgsd_jax import config, experiment, shard

compiles = []
jax.monitoring.register_event_duration_secs_listener(
    lambda name, secs, **kw: compiles.append(name)
    if name == "/jax/core/compile/backend_compile_duration" else None
)
out = {"devices": len(jax.devices())}
runs = [
    ("linear", {"task": "linear", "seeds": 5, "steps": 60, "methods": ["pgsd", "exact"],
                "method": {"pgsd": {"alpha": 0.05}, "exact": {"alpha": 0.05}}}),
    ("arm", {**config.load_raw(config.default_config_path()), "seeds": 3, "steps": 50}),
]
for task, raw in runs:
    cfg = config.from_dict(raw)
    problem = experiment.build_problem(cfg)
    # The arm compiles slowly: its PGSD learner only (the exact one shards alike).
    for name in cfg.methods if task == "linear" else ["pgsd"]:
        ref, _ = experiment.learn(problem, cfg.method[name], experiment.seed_keys(cfg), cfg.steps)
        for d in (2,):
            mesh = shard.seed_mesh(d)
            before = len(compiles)
            got, _ = experiment.learn(
                problem, cfg.method[name], experiment.seed_keys(cfg), cfg.steps, mesh=mesh
            )
            same = all(
                np.array_equal(a, b, equal_nan=True)
                for a, b in zip(jax.tree.leaves(ref), jax.tree.leaves(got), strict=True)
            )
            shapes = [list(np.shape(x)) for x in jax.tree.leaves(got)]
            out[f"{task} {name} {d}"] = {
                "identical": same, "compiles": len(compiles) - before,
                "shapes": shapes, "ref_shapes": [list(np.shape(x)) for x in jax.tree.leaves(ref)],
                "finite": bool(np.isfinite(got.cost).all()),
            }
    if task != "linear":
        # The same learning run on the hand-written JAX arm (a performance setting): the
        # per-step costs agree to float32 rounding, sharded or not.
        fast = config.from_dict({**raw, "env": {**raw.get("env", {}), "backend": "jax"}})
        fast_problem = experiment.build_problem(fast)
        for d in (None, 2):
            mesh = None if d is None else shard.seed_mesh(d)
            got, _ = experiment.learn(
                fast_problem, fast.method["pgsd"], experiment.seed_keys(fast), fast.steps,
                mesh=mesh,
            )
            out[f"arm backend jax {d}"] = {
                "cost_rel": float(np.max(np.abs(got.cost - ref.cost) / np.abs(ref.cost))),
                "theta_rel": float(
                    np.max(np.abs(got.theta - ref.theta)) / np.max(np.abs(ref.theta))
                ),
            }
        continue
    # Seeds mapped in batches (method.seed_batch, for contact models) instead of one vmap,
    # alone and per device: the same values to float rounding.
    ref, _ = experiment.learn(problem, cfg.method["exact"], experiment.seed_keys(cfg), cfg.steps)
    for d in (None, 2):
        mesh = None if d is None else shard.seed_mesh(d)
        method = dataclasses.replace(cfg.method["exact"], seed_batch=2)
        got, _ = experiment.learn(problem, method, experiment.seed_keys(cfg), cfg.steps, mesh=mesh)
        out[f"linear seed_batch {d}"] = float(np.max(np.abs(got.theta - ref.theta)))
    # The evaluation runs (also vmapped over seeds) shard the same way.
    theta = np.broadcast_to(problem.theta0, (cfg.seeds,) + problem.theta0.shape)
    a = experiment.evaluate_seeds(problem, theta, experiment.eval_keys(cfg), 20)
    mesh = shard.seed_mesh(2)
    b = experiment.evaluate_seeds(problem, theta, experiment.eval_keys(cfg), 20, mesh)
    out[f"{task} evaluate"] = all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
json.dump(out, open(OUT, "w"))
"""


@pytest.mark.slow
def test_seeds_sharded_over_two_devices_are_bit_identical_to_one_device(tmp_path):
    out = _run(SHARDED, tmp_path)
    assert out.pop("devices") == 2
    assert out.pop("linear evaluate")
    for d in ("None", "2"):
        # float32 through two implementations of the arm over 50 learning steps; a wrong
        # mass, damping or integrator in either would be off by percent.
        fast = out.pop(f"arm backend jax {d}")
        assert fast["cost_rel"] < 1e-3 and fast["theta_rel"] < 1e-4, (d, fast)
        assert out.pop(f"linear seed_batch {d}") < 1e-6, d
    assert len(out) == 3  # linear: pgsd and exact; arm: pgsd; each on 2 devices
    for key, r in out.items():
        # 5 and 3 seeds on 2 devices are padded to 6 and 4; the padding is dropped.
        assert r["identical"], key
        assert r["shapes"] == r["ref_shapes"], key
        assert r["finite"], key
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
    from pgsd_jax.store import Store

    store = Store(root)
    out = {}
    for p in sorted((root / "cells").glob("*.npz")):
        arrays, meta = store.load(p.stem)
        out[p.stem] = (arrays, meta)
    return out


@pytest.mark.slow
@pytest.mark.parametrize("split", ["seeds", "cells"])
def test_two_distributed_processes_on_localhost_equal_one_process(tmp_path, split):
    sweep_file = tmp_path / "sweep.toml"
    sweep_file.write_text(SWEEP_TOML)
    # One CPU device per process (the pgsd command would otherwise give each process one per
    # core), so that 'seeds' spans exactly the two processes' devices.
    env = {**os.environ, "PYTHONPATH": str(ROOT), "XLA_FLAGS": ONE_DEVICE, "PGSD_CACHE_DIR": "off"}
    cmd = [sys.executable, "-m", "pgsd_jax.cli", "sweep", str(sweep_file), "--quiet"]
    coordinator = f"localhost:{_free_port()}"
    procs = [
        subprocess.Popen(
            cmd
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
    one = subprocess.run(
        cmd + ["--out", str(tmp_path / "one")], env=env, capture_output=True, text=True
    )
    assert one.returncode == 0, one.stderr[-3000:]
    two, single = _store_arrays(tmp_path / "two"), _store_arrays(tmp_path / "one")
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
