"""The pgsd command's process-wide settings: one host device per core and the compilation
cache (pgsd_jax/experiments/runtime.py). They must be set before JAX starts, so the check runs in a
subprocess."""

from __future__ import annotations

import gc
import json
import os
import sys
import weakref
from pathlib import Path

import jax
import pytest
from conftest import JOBS, background

from pgsd_jax.experiments import runtime

ROOT = Path(__file__).resolve().parent.parent


def test_cache_dir_default_override_and_off(monkeypatch, tmp_path):
    monkeypatch.delenv(runtime.CACHE_ENV, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert runtime.cache_dir() == tmp_path / "pgsd-jax" / "jax"
    monkeypatch.setenv(runtime.CACHE_ENV, str(tmp_path / "elsewhere"))
    assert runtime.cache_dir() == tmp_path / "elsewhere"
    before = jax.config.jax_compilation_cache_dir
    for off in ("off", "", "0", "none"):
        monkeypatch.setenv(runtime.CACHE_ENV, off)
        assert runtime.cache_dir() is None
        assert runtime.use_cache() is None  # and JAX's cache setting is left alone
        assert jax.config.jax_compilation_cache_dir == before


def test_relax_gc_freezes_and_still_collects_cycles_made_afterwards():
    runtime.relax_gc()  # (this process's conftest has called it too, after collection)
    assert gc.get_threshold()[0] == 10_000 and gc.get_freeze_count() > 0

    class Node:
        pass

    a, b = Node(), Node()
    a.other, b.other = b, a  # a reference cycle: only the collector frees it
    ref = weakref.ref(a)
    del a, b
    assert gc.isenabled()
    keep = [[] for _ in range(30_000)]  # allocations: the collector runs on its own
    assert ref() is None, "the cycle was not collected"
    del keep


SETUP = """
import gc, json, os, sys, jax, jax.numpy as jnp
from pgsd_jax.experiments import runtime
runtime.setup(None if sys.argv[1] == "None" else int(sys.argv[1]))
threshold, frozen = gc.get_threshold(), gc.get_freeze_count()
if sys.argv[2] == "compile":
    # A function that takes over the cache's 0.1 s minimum to compile (400 unrolled steps).
    step = lambda x, _: (jnp.sin(x) @ jnp.cos(x).T, None)
    f = jax.jit(lambda x: jax.lax.scan(step, x, None, length=400, unroll=400)[0])
    f(jnp.ones((8, 8))).block_until_ready()
flags = os.environ.get("XLA_FLAGS", "")
print(json.dumps({"devices": len(jax.devices()), "cores": runtime.cores(), "flags": flags,
                  "gc": [threshold, frozen]}))
"""


def _spec(devices, directory, xla_flags="", compile=False):
    """The SETUP script as one process of a background job (tests/conftest.py)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "XLA_FLAGS": xla_flags}
    env[runtime.CACHE_ENV] = str(directory / "cache")
    args = [sys.executable, "-c", SETUP, str(devices), "compile" if compile else "-"]
    return args, {"env": env}


ASKED = max(1, runtime.cores() - 1)  # as asked: fewer than the default (more are refused)
USER = "--xla_cpu_multi_thread_eigen=true"  # a user's own choice is kept
FLAG = "--xla_force_host_platform_device_count=1"  # an explicit XLA flag of the user's


def _setups(directory):
    """Four setups side by side: the default (compiling), the user's Eigen flag, fewer devices
    than cores, an explicit device count."""
    return [
        _spec(None, directory, compile=True),
        _spec(None, directory, USER),
        _spec(ASKED, directory),
        _spec(None, directory, FLAG),
    ]


def _result(proc) -> dict:
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.mark.slow  # four fresh interpreters (JAX set up in each)
@background(lambda items: JOBS.submit("runtime setups", _setups))
def test_setup_gives_one_device_per_core_or_as_asked_and_fills_the_cache():
    default, own_eigen, fewer, forced = JOBS.result("runtime setups", _setups, timeout=300)
    out = _result(default)
    assert out["devices"] == out["cores"] == runtime.cores()
    assert runtime.SINGLE_THREADED_EIGEN in out["flags"].split()
    # the collector: the young generation after 10,000 allocations, what was imported frozen
    (threshold, frozen) = out["gc"]
    assert threshold[0] == 10_000 and frozen > 10_000, out["gc"]
    assert _result(own_eigen)["flags"] == USER
    assert _result(fewer)["devices"] == ASKED
    assert _result(forced)["devices"] == 1  # wins over the default
    cache = JOBS.dir("runtime setups") / "cache"
    assert any(cache.iterdir()), "nothing was written to the compilation cache"
