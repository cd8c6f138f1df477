"""The pgsd command's process-wide settings: one host device per core and the compilation
cache (pgsd_jax/runtime.py). They must be set before JAX starts, so the check runs in a
subprocess."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from pgsd_jax import runtime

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
from pgsd_jax import runtime
runtime.setup(None if sys.argv[1] == "None" else int(sys.argv[1]))
# A function that takes over the cache's 0.1 s minimum to compile (400 unrolled steps).
step = lambda x, _: (jnp.sin(x) @ jnp.cos(x).T, None)
f = jax.jit(lambda x: jax.lax.scan(step, x, None, length=400, unroll=400)[0])
f(jnp.ones((8, 8))).block_until_ready()
flags = os.environ.get("XLA_FLAGS", "")
print(json.dumps({"devices": len(jax.devices()), "cores": runtime.cores(), "flags": flags}))
"""


def _setup(devices, tmp_path, xla_flags=""):
    env = {**os.environ, "PYTHONPATH": str(ROOT), "XLA_FLAGS": xla_flags}
    env[runtime.CACHE_ENV] = str(tmp_path / "cache")
    proc = subprocess.run(
        [sys.executable, "-c", SETUP, str(devices)], env=env, capture_output=True, text=True
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_setup_gives_one_device_per_core_or_as_asked_and_fills_the_cache(tmp_path):
    out = _setup(None, tmp_path)
    assert out["devices"] == out["cores"]
    assert runtime.SINGLE_THREADED_EIGEN in out["flags"].split()
    user = "--xla_cpu_multi_thread_eigen=true"  # a user's own choice is kept
    assert _setup(None, tmp_path, user)["flags"] == user
    assert _setup(3, tmp_path)["devices"] == 3
    # An explicit XLA flag of the user's wins over the default.
    flag = "--xla_force_host_platform_device_count=1"
    assert _setup(None, tmp_path, flag)["devices"] == 1
    assert any((tmp_path / "cache").iterdir()), "nothing was written to the compilation cache"
