"""The pgsd command's process-wide settings: one host device per core and the compilation
cache (pgsd_jax/experiments/runtime.py). They must be set before JAX starts, so the check runs in a
subprocess."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from pgsd_jax.experiments import runtime

ROOT = Path(__file__).resolve().parent.parent


def test_cache_dir_default_override_and_off(monkeypatch, tmp_path):
    monkeypatch.delenv(runtime.CACHE_ENV, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert runtime.cache_dir() == tmp_path / "pgsd-jax" / "jax"
    monkeypatch.setenv(runtime.CACHE_ENV, str(tmp_path / "elsewhere"))
    assert runtime.cache_dir() == tmp_path / "elsewhere"
    for off in ("off", "", "0", "none"):
        monkeypatch.setenv(runtime.CACHE_ENV, off)
        assert runtime.cache_dir() is None


SETUP = """
import json, os, sys, jax, jax.numpy as jnp
from pgsd_jax.experiments import runtime
runtime.setup(None if sys.argv[1] == "None" else int(sys.argv[1]))
if sys.argv[2] == "compile":
    # A function that takes over the cache's 0.1 s minimum to compile (400 unrolled steps).
    step = lambda x, _: (jnp.sin(x) @ jnp.cos(x).T, None)
    f = jax.jit(lambda x: jax.lax.scan(step, x, None, length=400, unroll=400)[0])
    f(jnp.ones((8, 8))).block_until_ready()
flags = os.environ.get("XLA_FLAGS", "")
print(json.dumps({"devices": len(jax.devices()), "cores": runtime.cores(), "flags": flags}))
"""


def _start(devices, tmp_path, xla_flags="", compile=False):
    """The SETUP script in a subprocess (started, not waited for: the checks run side by side)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "XLA_FLAGS": xla_flags}
    env[runtime.CACHE_ENV] = str(tmp_path / "cache")
    args = [sys.executable, "-c", SETUP, str(devices), "compile" if compile else "-"]
    pipe = subprocess.PIPE
    return subprocess.Popen(args, env=env, stdout=pipe, stderr=pipe, text=True)


def _result(proc) -> dict:
    stdout, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 0, stderr[-2000:]
    return json.loads(stdout.strip().splitlines()[-1])


def test_setup_gives_one_device_per_core_or_as_asked_and_fills_the_cache(tmp_path):
    asked = max(1, runtime.cores() - 1)  # as asked: fewer than the default (more are refused)
    user = "--xla_cpu_multi_thread_eigen=true"  # a user's own choice is kept
    flag = "--xla_force_host_platform_device_count=1"  # an explicit XLA flag of the user's
    default, own_eigen, fewer, forced = (
        _start(None, tmp_path, compile=True),
        _start(None, tmp_path, user),
        _start(asked, tmp_path),
        _start(None, tmp_path, flag),
    )
    out = _result(default)
    assert out["devices"] == out["cores"] == runtime.cores()
    assert runtime.SINGLE_THREADED_EIGEN in out["flags"].split()
    assert _result(own_eigen)["flags"] == user
    assert _result(fewer)["devices"] == asked
    assert _result(forced)["devices"] == 1  # wins over the default
    assert any((tmp_path / "cache").iterdir()), "nothing was written to the compilation cache"
